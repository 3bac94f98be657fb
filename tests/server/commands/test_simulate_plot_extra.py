"""matplotlib is the `plot` extra: `simulate --plot` without it refuses at once, naming the extra.

The import is made to fail for real, in a fresh interpreter (`sys.modules["matplotlib"] = None`
makes `import matplotlib` raise ImportError), not by patching names in this process.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from server.commands.simulate import PLOT_EXTRA_HINT

WITHOUT_MATPLOTLIB = (
    "import sys; sys.modules['matplotlib'] = None; from server.cli import main; sys.exit(main())"
)


def _simulate(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", WITHOUT_MATPLOTLIB, "simulate", "--duration", "1", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )


def test_plot_without_matplotlib_names_the_extra_and_writes_nothing(tmp_path: Path) -> None:
    done = _simulate(tmp_path, "--out", "x.csv", "--plot", "x.png")
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == f"teletherm simulate: error: {PLOT_EXTRA_HINT}"
    assert "pip install 'teletherm[plot]'" in done.stderr
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.png").exists()


def test_simulate_without_plot_needs_no_matplotlib(tmp_path: Path) -> None:
    done = _simulate(tmp_path, "--out", "x.csv", "--json")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "x.csv").read_text().startswith("t_s,")
