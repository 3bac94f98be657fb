"""Plant identification (issue 16 item 4): a bounded excitation and a least-squares fit recover a
perturbed rig's parameters, on the simulator and through a real pty to the board emulator.

Tolerance: each parameter within 3 standard errors (the fit's Cramer-Rao bound from the noise
it measures, server/tuning/fit.py) plus 0.5 % on the simulator - the model is the simulator's
own stack, so only noise is left - and plus 3 % through the emulator, whose commands reach the
plant ~1 ms late at 100 Hz ticks (the reported current is the one held since the last reading,
so a level change is charged a tick early by up to a tenth of a tick), the heat sink's loss
excepted (see the test). The parameters the loops depend on must also be determined to 10 %
(the fit's `usable`).
"""

from __future__ import annotations

import pytest

from drivers.base import Side
from drivers.emulator import Emulator
from drivers.rig import Rig
from drivers.sim.board import SimBoard
from drivers.sim.plant import Plant, PlantConfig
from server.tuning.errors import Refused
from server.tuning.excitation import ExcitationPlan, run_excitation
from server.tuning.fit import fit_side
from tests.server.tuning.boards import Miswired, perturbed_config

FREE = PlantConfig(finger_present=False)


def _check(fit, truth, slack: float) -> list[str]:  # type: ignore[no-untyped-def]
    bad = []
    for key, true in truth.items():
        err = fit.values[key] / true - 1
        bound = 3 * fit.stderr_rel[key] + slack
        if abs(err) > bound:
            bad.append(f"{fit.side} {key}: {100 * err:+.2f} % (bound {100 * bound:.2f} %)")
    return bad


# slow: ~25 s each on a quiet machine (a 60 s excitation simulated and fitted): `make check`
# stays fast, `make test` runs both
@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_perturbed_simulator_is_recovered(seed: int) -> None:
    cfg, truth = perturbed_config(seed, 0.3, FREE)
    board = SimBoard(Plant(cfg, seed=seed))
    board.connect()
    rec = run_excitation(board, ExcitationPlan(duration_s=30.0, seed=seed))
    assert rec.probe["master"]["face_change_c"] < 0 < rec.probe["master"]["plate_change_c"]
    for side in Side:
        fit = fit_side(side.value, rec.sides[side].arrays(), rec.rate_hz)
        assert fit.usable, fit.reasons
        assert _check(fit, truth, 0.005) == []
        # the excitation stayed bounded: inside the band around the start and the current limit
        face = rec.sides[side].arrays()["face_c"]
        assert face.max() - face.min() < 2 * (5.0 + 1.0)
        assert max(abs(i) for i in rec.sides[side].current_a) <= 0.8 + 1e-9


@pytest.mark.process
def test_perturbed_emulator_is_recovered_through_a_pty() -> None:
    cfg, truth = perturbed_config(3, 0.3, FREE)
    backend = SimBoard(Plant(cfg, seed=3), watchdog_s=None)
    with Emulator(backend, layout="one", rate_hz=1000.0) as emu:
        rig = Rig.from_ports(emu.path("board"), stale_after_s=0.25)  # as identify-plant
        rig.connect()
        try:
            rec = run_excitation(rig, ExcitationPlan(duration_s=30.0, seed=3))
        finally:
            rig.close()
    bad = []
    for side in Side:
        fit = fit_side(side.value, rec.sides[side].arrays(), rec.rate_hz)
        assert fit.usable, fit.reasons
        # The heat sink's loss is the slowest pole (~60 s): a 30 s run sees half a turn of it,
        # and the host's timing jitter, which the model does not have, biases it most (-32 %
        # seen under load): judged loosely; it sets the drift over minutes, not the loops.
        slow = {"sink_to_ambient_w_per_k"}
        bad += _check(fit, {k: v for k, v in truth.items() if k not in slow}, 0.03)
        for key in slow:
            err = fit.values[key] / truth[key] - 1
            if abs(err) > 0.5:
                bad.append(f"{side} {key}: {100 * err:+.1f} %")
        print(side, {k: f"{100 * (fit.values[k] / truth[k] - 1):+.1f}%" for k in truth})
    assert bad == []


def test_a_module_wired_backwards_is_refused_before_anything_is_fitted() -> None:
    board = Miswired(Plant(FREE), side=Side.SLAVE)
    board.connect()
    with pytest.raises(Refused) as info:
        run_excitation(board, ExcitationPlan(duration_s=20.0))
    assert info.value.reason == "wrong_direction"
    assert "slave" in str(info.value) and "inverted" in str(info.value)
    assert board.drive_currents == (0.0, 0.0)  # drives off


def test_a_finger_on_the_display_is_refused() -> None:
    board = SimBoard(Plant(PlantConfig()))  # finger present
    board.connect()
    with pytest.raises(Refused) as info:
        run_excitation(board, ExcitationPlan(duration_s=20.0))
    assert info.value.reason == "contact"
    assert "finger" in str(info.value)


def test_a_dead_channel_is_no_response() -> None:
    class Dead(SimBoard):
        def current_for(self, side, cmd):  # type: ignore[no-untyped-def]
            return 0.0 if side is Side.MASTER else super().current_for(side, cmd)

    board = Dead(Plant(FREE))
    board.connect()
    with pytest.raises(Refused) as info:
        run_excitation(board, ExcitationPlan(duration_s=20.0))
    assert info.value.reason == "no_response"
