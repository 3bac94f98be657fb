"""Auto-tuning (issue 16 item 5): model-based gains with stated margins, the relay fallback, and
the TEC-autotuner failures: runs that never finish, noisy sensors, the wrong drive direction."""

from __future__ import annotations

import math
from typing import Any

import pytest

from drivers.base import Side
from drivers.sim.board import SimBoard
from drivers.sim.plant import Plant, PlantConfig
from drivers.sim.sensors import ThermocoupleT
from server.control.schemes import COUPLINGS, DEFAULT_GAINS, make_controller, merge_gains
from server.tuning.design import design_pi
from server.tuning.errors import Refused
from server.tuning.loops import loop_plants
from server.tuning.proposal import propose
from server.tuning.relay import RelayPlan, run_relay
from tests.server.tuning.boards import Miswired, perturbed_config

FREE = PlantConfig(finger_present=False)


@pytest.fixture(scope="module", params=["matched", "margin"])
def proposal(request: pytest.FixtureRequest) -> dict[str, Any]:
    cfg, _ = perturbed_config(5, 0.3)
    return propose(cfg, steps=True, method=request.param)


def test_every_scheme_gets_gains_the_gains_api_takes_with_stated_margins(
    proposal: dict[str, Any],
) -> None:
    assert set(proposal["schemes"]) == set(COUPLINGS)
    for scheme, entry in proposal["schemes"].items():
        body = entry["apply"]["body"]
        assert entry["apply"] == {"method": "PUT", "path": "/api/control/coupling", "body": body}
        assert body["coupling"] == scheme
        merged = merge_gains(DEFAULT_GAINS[scheme], body["gains"])  # what the API does
        make_controller(scheme, rate_hz=1000.0, gains=merged)
        for loop, m in entry["margins"].items():
            assert entry["method"][loop] in ("matched", "margin")
            if entry["method"][loop] == "margin":
                assert m["gain_margin"] >= 2.0 - 1e-6, (scheme, loop, m)
                assert m["phase_margin_deg"] >= 45.0 - 1.0, (scheme, loop, m)
            else:  # the sweep's gains, rescaled: the margins they had on the nominal rig
                assert m["gain_margin"] >= 2.0 and m["phase_margin_deg"] >= 25.0, (scheme, loop, m)
            step = entry["predicted_step"][loop]
            assert len(step["t_s"]) == len(step["y"]) == len(step["u_a"]) > 10
            # the predicted response reaches the step: integral action, a stable loop
            assert abs(step["y"][-1] / step["step"] - 1) < 0.1, (scheme, loop)
        assert entry["bilateral"]["scale"] > 0
        assert entry["bilateral"]["gain_margin"] >= 2.0


def test_temperature_loops_meet_the_targets_heating_and_cooling_apart(
    proposal: dict[str, Any],
) -> None:
    for loop in ("master_temp", "slave_temp"):
        info = proposal["loops"][loop]
        for direction in ("heating", "cooling"):
            d = info[direction]
            assert d["gain_margin"] >= 2.0 and d["phase_margin_deg"] >= 45.0 - 1.0
        # heating adds R I0 to alpha T: a stiffer plant, hence lower gains than cooling
        assert info["heating"]["kp"] < info["cooling"]["kp"]
        assert info["local_limit"]["kp"] <= min(info["heating"]["kp"], info["cooling"]["kp"])


def test_a_stronger_module_gets_lower_gains() -> None:
    base = design_pi(loop_plants(PlantConfig(), "master_temp", "heating"), 1000.0)
    strong = PlantConfig().with_(
        module=PlantConfig().module.__class__(0.0125 * 1.3, 1.0, 0.0585, "strong")
    )
    tuned = design_pi(loop_plants(strong, "master_temp", "heating"), 1000.0)
    assert tuned.kp < base.kp
    assert tuned.gain_margin >= 2.0 and tuned.phase_margin_deg >= 44.0


def _relay(cfg: PlantConfig, plan: RelayPlan, board_cls: type[SimBoard] = SimBoard, **kw: Any):  # type: ignore[no-untyped-def]
    board = board_cls(Plant(cfg, seed=2), **kw)
    board.connect()
    return board, run_relay(board, plan)


@pytest.mark.parametrize("side", [Side.MASTER, Side.SLAVE])
def test_relay_gains_do_not_move_10x_on_a_10x_noisier_sensor(side: Side) -> None:
    _, clean = _relay(FREE, RelayPlan(side=side))
    noisy_cfg = FREE.with_(thermocouple=ThermocoupleT(noise_c=0.2))
    _, noisy = _relay(noisy_cfg, RelayPlan(side=side))
    assert noisy.noise_c > 5 * clean.noise_c
    # The hysteresis the noise needs moves the relay's point off -180 deg (asin(eps/a) ~20 deg
    # here, relay.py): the gains move by up to ~2x, never 10x.
    assert 0.4 < noisy.kp / clean.kp < 2.5, (clean.as_dict(), noisy.as_dict())
    assert 0.4 < noisy.ki / clean.ki < 2.5
    assert clean.gain_margin > 2.5 and math.isfinite(clean.tu_s)


def test_a_relay_that_never_oscillates_times_out_with_its_reason() -> None:
    plan = RelayPlan(amplitude_a=0.05, max_amplitude_a=0.05, hysteresis_c=2.0, max_duration_s=30.0)
    board = SimBoard(Plant(FREE))
    board.connect()
    with pytest.raises(Refused) as info:
        run_relay(board, plan)
    assert info.value.reason == "timeout"
    assert "30 s" in str(info.value) and "raise the amplitude" in str(info.value)
    assert board.plant.time_s <= 30.0 + 1e-6  # bounded by plant time, not left running
    assert board.drive_currents == (0.0, 0.0)


def test_a_relay_on_an_inverted_drive_is_refused() -> None:
    board = Miswired(Plant(FREE), side=Side.MASTER)
    board.connect()
    with pytest.raises(Refused) as info:
        run_relay(board, RelayPlan(side=Side.MASTER))
    assert info.value.reason == "wrong_direction"
    assert board.drive_currents == (0.0, 0.0)
    # and it stopped well inside the display's limits (band 4 C around the start)
    assert 32.0 - 4.5 < board.plant.truth().T_display_c < 32.0 + 4.5


class _StarvedClock:
    """A host clock on a starved machine: every look at it, a second has gone."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 1.0
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def test_real_time_runs_give_up_on_a_starved_host_with_the_drives_off() -> None:
    from server.tuning.excitation import ExcitationPlan, run_excitation

    board = SimBoard(Plant(FREE))
    board.connect()
    clock = _StarvedClock()
    with pytest.raises(Refused) as info:
        run_excitation(board, ExcitationPlan(duration_s=20.0), clock=clock, sleep=clock.sleep,
                       realtime=True)  # fmt: skip
    assert info.value.reason == "timeout" and "wall time" in str(info.value)
    assert clock.now < 20.0 + 30.0 + 10.0  # duration + margin (+ the first readings), not forever
    assert board.drive_currents == (0.0, 0.0)
    clock = _StarvedClock()
    with pytest.raises(Refused) as info:
        run_relay(board, RelayPlan(max_duration_s=20.0), clock=clock, sleep=clock.sleep,
                  realtime=True)  # fmt: skip
    assert info.value.reason == "timeout"
    assert clock.now < 20.0 + 30.0 + 10.0  # + the wait for the first fresh readings
    assert board.drive_currents == (0.0, 0.0)
