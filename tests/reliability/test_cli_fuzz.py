"""Bad command-line arguments, fuzzed with hypothesis: a clear one-line error, never a traceback.

Each example runs the real `teletherm` command in a subprocess (so a value that slips through and
starts a server is caught by the timeout instead of hanging the suite). The values are ones no
numeric option may accept — not a number, NaN, infinities, overflow, a fraction for an integer —
plus unknown options, so every example must end with exit status 2, a message on stderr naming
the command, and no Python traceback.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.cli import COMMANDS, build_parser

pytestmark = pytest.mark.process  # the real `teletherm serve` (or CLI) subprocess is the point

#: Values that no float or int option may take.
BAD_NUMBERS = ["nan", "NaN", "inf", "-inf", "1e400", "-1e400", "", " ", "0x", "12abc", "1,5"]
BAD_INTS = [*BAD_NUMBERS, "1.5", "1e3.2", "99999999999999999999999"]
GARBAGE = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12
)


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("teletherm has no subcommands")


#: Metavars that name a unit: the option takes a number even when argparse does not convert it.
UNIT_METAVARS: dict[str, type] = {
    "C": float, "S": float, "HZ": float, "A": float, "V": float, "W": float, "MS": float, "N": int
}  # fmt: skip


def _numeric_kind(kind: object) -> type | None:
    """int or float when argparse's `type` turns text into that number (built-in or custom)."""
    if kind in (int, float):
        return kind  # type: ignore[return-value]
    if not callable(kind) or kind is str:
        return None
    try:
        value = kind("1")
    except Exception:
        try:
            value = kind("1.0")
        except Exception:
            return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return type(value)


def _numeric_options(sub: argparse.ArgumentParser) -> list[tuple[str, type]]:
    """(option string, int|float) for every option whose argparse type makes a number."""
    found: list[tuple[str, type]] = []
    for action in sub._actions:
        kind = _numeric_kind(action.type) if action.option_strings else None
        if kind is None and action.option_strings and action.type is None:
            # Parsed by the command itself (e.g. `simulate`): the metavar says it is a number.
            kind = UNIT_METAVARS.get(str(action.metavar))
        if kind is not None and not action.choices:
            long_opts = [o for o in action.option_strings if o.startswith("--")]
            found.append(((long_opts or action.option_strings)[0], kind))
    return found


def _run(argv: list[str], tmp: Path) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "TELETHERM_DATA_DIR": str(tmp / "data"),
        "TELETHERM_TOKEN": "fuzz-token-not-secret",
        "PYTHONWARNINGS": "ignore",
    }
    try:
        return subprocess.run(
            [sys.executable, "-m", "server", *argv],
            capture_output=True,
            text=True,
            timeout=60,  # a usage error is quick; the bound only catches a server left running
            env=env,
            cwd=tmp,
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired as exc:  # pragma: no cover - the failure we look for
        raise AssertionError(f"teletherm {argv!r} was accepted and kept running") from exc


def _check_clear_error(argv: list[str], done: subprocess.CompletedProcess[str]) -> None:
    assert "Traceback" not in done.stderr, f"teletherm {argv!r} crashed:\n{done.stderr}"
    assert done.returncode == 2, (
        f"teletherm {argv!r} exited {done.returncode}, expected 2 (usage error)\n"
        f"stdout: {done.stdout[-500:]}\nstderr: {done.stderr[-500:]}"
    )
    assert "teletherm" in done.stderr and "error" in done.stderr.lower(), done.stderr


COMMAND_NAMES = [name.replace("_", "-") for name, _ in COMMANDS]
#: The commands with a numeric option (the others have nothing for the first test to fuzz).
NUMERIC_COMMANDS = [name for name in COMMAND_NAMES if _numeric_options(_subparsers()[name])]


def test_most_commands_have_numeric_options_to_fuzz() -> None:
    assert {"serve", "simulate"} <= set(NUMERIC_COMMANDS), NUMERIC_COMMANDS


@pytest.mark.parametrize("cli_name", NUMERIC_COMMANDS)
def test_bad_numeric_values_are_clear_usage_errors(cli_name: str, tmp_path_factory) -> None:
    options = _numeric_options(_subparsers()[cli_name])

    @settings(
        max_examples=3,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(data=st.data())
    def check(data: st.DataObject) -> None:
        option, kind = data.draw(st.sampled_from(options), label="option")
        value = data.draw(st.sampled_from(BAD_INTS if kind is int else BAD_NUMBERS), label="value")
        argv = [cli_name, f"{option}={value}"]
        _check_clear_error(argv, _run(argv, tmp_path_factory.mktemp("cli")))

    check()


@pytest.mark.parametrize("cli_name", COMMAND_NAMES)
def test_unknown_options_are_clear_usage_errors(cli_name: str, tmp_path_factory) -> None:
    @settings(
        max_examples=1,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(junk=GARBAGE)
    def check(junk: str) -> None:
        argv = [cli_name, f"--no-such-option-{junk.encode().hex()}", junk]
        _check_clear_error(argv, _run(argv, tmp_path_factory.mktemp("cli")))

    check()
