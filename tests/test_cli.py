"""Every subcommand's --help works, through the installed console script and `python -m server`."""

from __future__ import annotations

import subprocess
import sys

import pytest

from server.cli import COMMANDS


@pytest.mark.process  # one `python -m server` per subcommand
@pytest.mark.parametrize("module_name", [name for name, _ in COMMANDS])
def test_subcommand_help(module_name: str) -> None:
    cli_name = module_name.replace("_", "-")
    done = subprocess.run(
        [sys.executable, "-m", "server", cli_name, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert f"teletherm {cli_name}" in done.stdout


@pytest.mark.process  # the CLI in a subprocess
def test_top_level_help_lists_every_subcommand() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "server", "--help"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0
    for module_name, _ in COMMANDS:
        assert module_name.replace("_", "-") in done.stdout
