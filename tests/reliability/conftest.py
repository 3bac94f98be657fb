"""Fixtures for the reliability suite: the real server process, started and always killed.

Each is a `process`-tier fixture: the tests that use it are marked `process` at collection."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.server import ServerProcess, free_port
from tests.support.tiers import tier


@pytest.fixture(scope="session")
@tier("process")
def shared_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """One server for the read-mostly tests (security, subject scope, websocket bad input).

    Started without `--host`, so it also shows the default bind address."""
    proc = ServerProcess(
        data_dir=tmp_path_factory.mktemp("srv") / "data", port=free_port(), host=None
    )
    try:
        yield proc.start()
    finally:
        proc.stop()
        proc.kill()


@pytest.fixture(scope="module")
@tier("process")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A server of its own for schemathesis, whose requests change the station's state."""
    proc = ServerProcess(data_dir=tmp_path_factory.mktemp("fuzz") / "data", port=free_port())
    try:
        yield proc.start()
    finally:
        proc.stop()
        proc.kill()
