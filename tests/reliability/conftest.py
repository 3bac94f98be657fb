"""Fixtures for the reliability suite: the real server process, started and always killed."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.reliability.serverproc import ServerProcess, free_port, require_serve


@pytest.fixture
def server(tmp_path: Path) -> Iterator[ServerProcess]:
    """`teletherm serve` on the simulator, on a free loopback port, with a known token."""
    require_serve()
    proc = ServerProcess(data_dir=tmp_path / "data", port=free_port())
    try:
        yield proc.start()
    finally:
        proc.stop()
        proc.kill()


@pytest.fixture(scope="session")
def shared_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """One server for the read-mostly tests (security, subject scope, websocket bad input).

    Started without `--host`, so it also shows the default bind address."""
    require_serve()
    proc = ServerProcess(
        data_dir=tmp_path_factory.mktemp("srv") / "data", port=free_port(), host=None
    )
    try:
        yield proc.start()
    finally:
        proc.stop()
        proc.kill()


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A server of its own for schemathesis, whose requests change the station's state."""
    require_serve()
    proc = ServerProcess(data_dir=tmp_path_factory.mktemp("fuzz") / "data", port=free_port())
    try:
        yield proc.start()
    finally:
        proc.stop()
        proc.kill()
