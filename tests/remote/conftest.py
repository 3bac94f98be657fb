"""The stations of tests/remote: one pair (slave, relay, master) for the whole directory."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.remote.stations import DELAY_MS, JITTER_MS, Pair, RelayProcess, station
from tests.support.server import ServerProcess
from tests.support.tiers import tier


@pytest.fixture(scope="package")
@tier("process")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pair]:
    root = tmp_path_factory.mktemp("stations")
    slave = station(root / "slave", "slave")
    relay: RelayProcess | None = None
    master: ServerProcess | None = None
    try:
        slave.start()
        relay = RelayProcess(
            slave.base, ("--delay-ms", str(DELAY_MS), "--jitter-ms", str(JITTER_MS))
        ).start()
        master = station(root / "master", "master", "--slave", relay.base).start()
        yield Pair(slave, relay, master)
    finally:
        for proc in (master, relay, slave):
            if proc is not None:
                proc.kill()
