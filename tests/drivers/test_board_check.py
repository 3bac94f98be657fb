"""`teletherm board-check` against the board emulator on real ptys: it passes the reference
board (a separate `teletherm board-emulator` process) and names the broken clause of
docs/protocol.md for each deliberately defective board."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator

import pytest

from drivers.boardcheck.report import text
from drivers.boardcheck.run import check
from drivers.emulator import Emulator
from drivers.protocol.board_firmware import BoardFirmware
from tests.drivers.defects import DEFECTS


@pytest.fixture
def emulator_process() -> Iterator[tuple[subprocess.Popen[str], dict[str, str]]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "board-emulator", "--layout", "two", "--no-stdin"],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    paths = {}
    while len(paths) < 2:
        line = proc.stdout.readline()
        assert line, "board-emulator exited before printing its ports"
        name, path = line.split()
        paths[name] = path
    yield proc, paths
    proc.terminate()
    proc.wait(timeout=10)


def test_the_reference_emulator_passes_every_clause(
    emulator_process: tuple[subprocess.Popen[str], dict[str, str]],
) -> None:
    _, paths = emulator_process
    out = subprocess.run(
        [sys.executable, "-m", "server", "board-check", paths["master"], paths["slave"], "--json"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    report = json.loads(out.stdout)
    failed = [
        (b["port"], c["clause"], c["detail"])
        for b in report["boards"]
        for c in b["clauses"]
        if c["status"] == "fail"
    ]
    assert out.returncode == 0 and report["ok"], failed
    assert report["pair"]["status"] == "pass"
    for board in report["boards"]:
        clauses = {c["clause"]: c for c in board["clauses"]}
        assert len(clauses) == 23  # every clause of docs/protocol.md but 3.4 (the pair's)
        assert clauses["5.4"]["figures"]["detail_ms"] >= 100
        assert clauses["5.3"]["figures"]["1000Hz"]["steps_of_one_period"] >= 5


def test_a_bad_port_is_a_failure_not_a_crash() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "server", "board-check", "/nonexistent/tty"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1 and "cannot open /nonexistent/tty" in out.stdout


@pytest.mark.parametrize("defect", list(DEFECTS))
def test_each_defect_is_named_by_its_clause(defect: str) -> None:
    firmware, clause = DEFECTS[defect]
    with Emulator(layout="one", firmware=firmware) as emu:
        result = check([emu.path("board")])
        assert emu.error is None
    (board,) = result.boards
    verdict = board.verdicts[clause]
    assert not result.passed
    assert verdict.status == "fail", (
        f"{defect}: clause {clause} was {verdict.status}\n{text(result)}"
    )
    assert f"FAIL {clause}" in text(result)


def test_the_unmodified_firmware_class_passes_in_process() -> None:
    """The control for the defects above: the same harness with the reference firmware."""
    with Emulator(layout="one", firmware=BoardFirmware) as emu:
        result = check([emu.path("board")])
    assert result.passed, text(result)
