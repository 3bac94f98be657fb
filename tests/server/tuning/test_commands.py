"""`teletherm identify-plant`, `simulate --station`, `autotune` as a user runs them (in-process
`server.cli.main` on real files)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers.sim.plant import PlantConfig
from drivers.sim.station import FORMAT, config_from_station, load_station, plant_values
from server.cli import main


@pytest.mark.slow  # three CLI runs in subprocesses, ~15 s quiet; the refusals below stay fast
def test_identify_then_simulate_then_autotune(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    station = tmp_path / "station.json"
    rc = main(["identify-plant", "--out", str(station), "--perturb", "0.3", "--seed", "7",
               "--duration", "20"])  # fmt: skip
    out = capsys.readouterr()
    assert rc == 0, out.err
    profile = json.loads(station.read_text())
    assert profile["format"] == FORMAT and profile["usable"] is True
    for key, true in profile["truth"].items():  # the answer key of --perturb
        assert abs(profile["plant"][key] / true - 1) < 0.1, key
    assert "error" in out.out and "finger OFF" in out.err
    cfg = load_station(station)
    assert cfg.module.seebeck_v_per_k == pytest.approx(profile["plant"]["seebeck_v_per_k"])

    rc = main(["simulate", "--station", str(station), "--duration", "2", "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and summary["station"] == str(station)

    gains = tmp_path / "gains.json"
    rc = main(["autotune", "--station", str(station), "--out", str(gains)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    proposal = json.loads(gains.read_text())
    assert proposal["station"] == str(station)
    assert "gain margin" in out.out


def test_a_nominal_profile_simulates_the_nominal_rig() -> None:
    nominal = PlantConfig()
    cfg = config_from_station({"format": FORMAT, "plant": plant_values(nominal)})
    assert plant_values(cfg) == pytest.approx(plant_values(nominal), rel=1e-12)
    assert cfg.flux_sensor.resistance_m2k_per_w == pytest.approx(
        nominal.flux_sensor.resistance_m2k_per_w
    )
    assert cfg.material == nominal.material and cfg.finger_present


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("not json", "not JSON"),
        ('{"format": "other"}', "not a station profile"),
        (json.dumps({"format": FORMAT, "plant": {"resistance_ohm": -1}}), "resistance_ohm"),
        (json.dumps({"format": FORMAT, "plant": {"resistence_ohm": 1}}), "unknown"),
    ],
)
def test_a_bad_station_file_is_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, message: str
) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    assert main(["simulate", "--station", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert message in err and str(bad) in err and len(err.strip().splitlines()) == 1


def test_autotune_refuses_a_profile_whose_fit_is_not_usable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "station.json"
    reasons = ["master: rms residual 7.10 x noise (> 2): the stack model does not explain it"]
    bad.write_text(json.dumps({"format": FORMAT, "plant": {}, "usable": False,
                               "reasons": reasons}))  # fmt: skip
    out = tmp_path / "gains.json"
    assert main(["autotune", "--station", str(bad), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "refused: bad_fit" in err and "rms residual" in err and "--relay" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--relay", "--method", "sweep"], "--method is for --station"),
        (["--station", "s.json", "--method", "sweep", "--jobs", "0"], "--jobs must be 1..64"),
    ],
)
def test_autotune_sweep_arguments_are_checked_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    out = tmp_path / "gains.json"
    assert main(["autotune", *args, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
