"""`teletherm simulate`: the public interface of issue 2 section 3 and the Fig. 5 shape."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.board import SimBoard
from server.cli import main
from server.control.hold import DisplayHold
from server.control.limits import SafetyLimits
from server.control.loop import ControlLoop
from server.control.offline import COLUMNS, Scenario, run_scenario
from server.control.supervisor import Supervisor

FIG5 = [
    "--finger-temp",
    "37",
    "--display-temp",
    "25",
    "--robot-temp",
    "17",
    "--object-temp",
    "15",
    "--contact-at",
    "0",
]
ISSUE_COLUMNS = [
    "t_s",
    "T_finger_c",
    "T_display_c",
    "T_robot_c",
    "T_object_c",
    "phi_master_w",
    "phi_slave_w",
    "i_master_a",
    "i_slave_a",
    "contact",
]
JSON_KEYS = {
    "coupling",
    "material",
    "duration_s",
    "rate_hz",
    "steps",
    "wall_s",
    "realtime_factor",
    "stable",
    "safety_events",
    "display_temp_min_c",
    "display_temp_max_c",
    "rms_temperature_error_c",
    "rms_flux_error_w",
}


@pytest.mark.process  # the `teletherm` console script in a subprocess
def test_fig5_through_the_console_script(tmp_path: Path) -> None:
    out, png = tmp_path / "fig5.csv", tmp_path / "fig5.png"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "server",
            "simulate",
            *FIG5,
            "--duration",
            "5",
            "--out",
            str(out),
            "--plot",
            str(png),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no progress bar when piped
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(summary) >= JSON_KEYS
    assert summary["coupling"] == "none" and summary["material"] == "aluminum"
    assert summary["steps"] == 5000 and summary["rate_hz"] == 1000.0
    assert summary["stable"] is True and summary["safety_events"] == 0
    with open(out, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:10] == ISSUE_COLUMNS
    assert rows[0] == list(COLUMNS)
    assert len(rows) == 1 + 5000
    assert {r[9] for r in rows[1:]} <= {"0", "1"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow  # a 2-minute closed-loop run on a loaded machine
def test_fig5_shape_matches_the_seed() -> None:
    # Seed Fig. 5 (no control law): in each pair the warmer body cools and the cooler one warms,
    # the master pair converging (finger 37 -> down, display 25 -> up), heat flowing finger ->
    # display and robot -> object (eqs. 8 and 11 signs).
    r = run_scenario(
        Scenario(
            finger_temp_c=37,
            display_temp_c=25,
            robot_temp_c=17,
            object_temp_c=15,
            contact_at_s=0.0,
            duration_s=20.0,
        )
    )
    c = r.columns
    t = c["t_s"]
    at = {s: int(np.searchsorted(t, s)) for s in (0.0, 1.0, 5.0, 19.99)}
    finger, display = c["T_finger_c"], c["T_display_c"]
    assert finger[at[1.0]] < 37.0 - 1.0 and finger[at[19.99]] < finger[at[5.0]] < finger[at[1.0]]
    assert display[at[1.0]] > 25.5 and display[at[19.99]] > display[at[5.0]] > display[at[1.0]]
    gap = finger - display
    assert gap[at[19.99]] < gap[at[5.0]] < gap[at[1.0]] < 12.0  # converging
    assert np.all(c["phi_master_true_w"] > 0) and np.all(c["phi_slave_true_w"] > 0)
    robot, obj = c["T_robot_c"], c["T_object_c"]
    assert robot[at[1.0]] < 17.0 - 0.5  # the robot finger gives its heat to the colder object
    assert np.all(obj[at[1.0] :] > 15.0)
    assert r.metrics["contact_windows"] == 1


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--material", "unobtainium"], "unobtainium"),
        (["--material", "skin"], "skin"),
        (["--duration", "-1"], "--duration -1"),
        (["--duration", "nan"], "--duration"),
        (["--object-temp", "151"], "--object-temp 151"),
        (["--object-temp", "-41"], "--object-temp -41"),
        (["--finger-temp", "19"], "--finger-temp 19"),
        (["--finger-temp", "43"], "--finger-temp 43"),
        (["--finger-temp", "warm"], "warm"),
        (["--coupling", "force-force"], "force-force"),
        (["--rate", "0"], "--rate 0"),
        (["--contact-at", "2", "--release-at", "1"], "--release-at 1"),
        (["--seed", "x"], "--seed"),
    ],
)
def test_bad_values_are_one_line_naming_them_exit_2(
    argv: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "never.csv"
    assert (
        main(
            [
                "simulate",
                *argv,
                "--out",
                str(out),
                "--duration",
                argv[1] if argv[0] == "--duration" else "0.1",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and named in err
    assert not out.exists()


def test_bad_output_path_is_refused_before_running(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--out", "/nonexistent-dir/x.csv"]) == 2
    assert "/nonexistent-dir" in capsys.readouterr().err


@pytest.mark.parametrize("temp", ["150", "-40", "95", "-10"])
def test_hot_and_frozen_objects_inside_the_range_simulate(
    temp: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            ["simulate", "--object-temp", temp, "--contact-at", "0.1", "--duration", "1", "--json"]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["stable"] is True


def test_release_ends_the_contact_window() -> None:
    r = run_scenario(Scenario(contact_at_s=0.2, release_at_s=0.6, duration_s=1.0))
    c = r.columns
    inside = (c["t_s"] > 0.21) & (c["t_s"] < 0.6)
    assert np.all(c["contact"][inside] == 1.0)
    assert np.all(c["contact"][c["t_s"] > 0.61] == 0.0)
    assert np.all(c["phi_slave_true_w"][c["t_s"] > 0.61] == 0.0)
    assert r.metrics["contact_windows"] == 1


def test_a_coupling_runs_the_closed_loop(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        [
            "simulate",
            "--coupling",
            "temperature-temperature",
            "--material",
            "nylon",
            "--duration",
            "1.5",
            "--contact-at",
            "0.5",
            "--json",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["coupling"] == "temperature-temperature"
    assert summary["steps"] == 1500
    assert set(summary) >= JSON_KEYS


def test_each_tick_is_the_control_loops_own() -> None:
    # The simulator steps the live loop's ControlLoop: a display hold set between two ticks (as
    # the runtime's display_setpoint command does) replaces the coupling's master command and
    # still passes the supervisor, exactly as under `teletherm serve`.
    held_c = 30.0

    def hold(k: int, loop: ControlLoop, board: SimBoard) -> None:
        if k == 0:
            assert loop.overrun is not None  # the persistence rule is part of each tick
            loop.master_override = DisplayHold(held_c, 1000.0)

    s = Scenario(coupling="flux-flux", contact_at_s=None, duration_s=3.0)
    held = run_scenario(s, on_tick=hold).columns
    free = run_scenario(s).columns
    last = held["t_s"] > 2.5
    assert abs(float(np.mean(held["T_display_c"][last])) - held_c) < 0.2
    assert abs(float(np.mean(free["T_display_c"][last])) - held_c) > 1.0  # neutral is 32 C


def test_a_supervisor_trip_is_counted_and_drives_off() -> None:
    # The supervisor of the real loop acts here: a display limit above the start temperature
    # (32 C) trips at the first tick; the event is counted and the slave's drive is off.
    limits = SafetyLimits(display_min_c=33.0, neutral_c=34.0)
    r = run_scenario(
        Scenario(coupling="temperature-temperature", duration_s=0.5),
        supervisor=Supervisor(limits, rate_hz=1000.0),
    )
    summary = r.summary()
    assert summary["safety_events"] >= 1
    assert r.safety_events[0]["cause"] == "display_under_temp"
    assert np.all(r.columns["i_slave_a"] == 0.0)
