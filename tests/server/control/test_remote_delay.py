"""The couplings over a delayed link, on the full simulator (offline.run_scenario with link_*).

Stability (bounded display, no growing oscillation) of the chosen delay-robust scheme at 0, 50,
200 and 500 ms one-way delay (+10 % jitter, 1 % loss); the display limits never left by any
scheme; the exergy guard engages where a plain delayed scheme does not settle, and settles it.
Runs at 500 Hz (as tools/compare_delay.py) to keep them short; the whole sweep is `slow`.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from server.control.delay import DelayedPair, LinkModel
from server.control.limits import SafetyLimits
from server.control.offline import Scenario, SimulationResult, run_scenario
from server.control.pid import PIDGains
from server.control.remote import MODEL_MEDIATED, REMOTE_COUPLINGS

RATE_HZ = 500.0
TOUCH_S, RELEASE_S, DURATION_S = 1.0, 9.0, 10.0
DELAYS_S = (0.0, 0.05, 0.2, 0.5)


def run(
    coupling: str,
    delay_s: float,
    *,
    material: str = "aluminum",
    object_c: float = 22.0,
    guard: bool = False,
    gains: dict[str, PIDGains] | None = None,
) -> tuple[SimulationResult, DelayedPair]:
    link = LinkModel.issue(delay_s, seed=1)
    sc = Scenario(
        coupling=coupling,
        material=material,
        object_temp_c=object_c,
        contact_at_s=TOUCH_S,
        release_at_s=RELEASE_S,
        duration_s=DURATION_S,
        rate_hz=RATE_HZ,
        link_delay_s=delay_s,
        link_jitter_s=link.jitter_s,
        link_loss=link.loss,
        link_guard=guard,
        seed=1,
    )
    pair = DelayedPair(coupling, rate_hz=RATE_HZ, link=sc.link(), guard=guard, gains=gains)
    return run_scenario(sc, controller=pair), pair


def q2_j(res: SimulationResult) -> float:
    """Contact-induced heat from the finger in the 2 s after the touch (tools/compare_delay.py)."""
    c = res.columns
    t, phi = c["t_s"], c["phi_master_true_w"]
    k0, kb, k2 = np.searchsorted(t, [TOUCH_S, TOUCH_S - 0.1, TOUCH_S + 2.0])
    return float(np.sum(phi[k0:k2] - np.mean(phi[kb:k0])) / RATE_HZ)


def swing_c(res: SimulationResult, a: float, b: float) -> float:
    """Peak-to-peak of the display over [a, b) s, C."""
    t, td = res.columns["t_s"], res.columns["T_display_c"]
    return float(np.ptp(td[(t >= a) & (t < b)]))


def assert_in_limits(res: SimulationResult) -> None:
    lim = SafetyLimits()
    td = res.columns["T_display_c"]
    assert np.all(np.isfinite(td))
    assert lim.display_min_c <= float(td.min()) and float(td.max()) <= lim.display_max_c


@pytest.mark.parametrize("material", ["aluminum", "pine"])
def test_model_mediated_is_stable_at_every_delay_and_keeps_q2_at_200_ms(material: str) -> None:
    q2 = {}
    for d in DELAYS_S:
        res, _ = run(MODEL_MEDIATED, d, material=material)
        s = res.summary()
        assert s["stable"], (d, s["divergence"])
        assert s["safety_events"] == 0, d
        assert_in_limits(res)
        # no growing oscillation: the display's late swing is not larger than its early one
        assert swing_c(res, 6.0, 9.0) <= max(0.3, swing_c(res, 1.0, 4.0)), d
        q2[d] = q2_j(res)
    assert q2[0.0] > 0.1
    assert q2[0.2] >= 0.7 * q2[0.0], q2
    assert q2[0.05] >= 0.9 * q2[0.0], q2


def test_every_scheme_stays_in_the_display_limits_at_500_ms_on_hot_and_cold_objects() -> None:
    """Plain (the guard only ever scales a current down) on a 22 C aluminum and a 60 C copper
    block: the robot meets what would burn a finger; the display stays inside 15-43 C."""
    for coupling in REMOTE_COUPLINGS:
        for object_c, material in ((22.0, "aluminum"), (60.0, "copper")):
            res, _ = run(coupling, 0.5, material=material, object_c=object_c)
            assert_in_limits(res)


STIFF = {"master_temp": PIDGains(kp=2.0, ki=2.0), "slave_temp": PIDGains(kp=2.0, ki=2.0)}


def test_the_guard_engages_and_settles_a_limit_cycle_the_delay_causes() -> None:
    """Stiff T/T (2 A/K on both sides) at 500 ms: plain, the display keeps swinging ~4 C; guarded,
    the guard engages and the swing decays."""
    plain, plain_pair = run("temperature-temperature", 0.5, gains=STIFF)
    assert not plain.summary()["stable"]
    assert swing_c(plain, 7.0, 9.0) > 2.0
    assert swing_c(plain, 7.0, 9.0) >= 0.8 * swing_c(plain, 3.0, 5.0)  # not decaying
    guarded, pair = run("temperature-temperature", 0.5, gains=STIFF, guard=True)
    engaged = sum(g.engaged_s for g in (pair.master.guard, pair.slave.guard) if g is not None)
    assert engaged > 1.0
    assert guarded.summary()["stable"], guarded.summary()["divergence"]
    assert swing_c(guarded, 7.0, 9.0) < 0.5 * swing_c(plain, 7.0, 9.0)
    assert_in_limits(guarded)
    # and without delay the same gains do not need it as much: a stable one-host-like run
    fast, _ = run("temperature-temperature", 0.0, gains=STIFF)
    assert swing_c(fast, 7.0, 9.0) < swing_c(plain, 7.0, 9.0)
    assert plain_pair.master.guard is None


#: The slow tier's short form (it runs in `make test`): one material of each group, from the
#: best conductor to the best insulator. The whole catalogue (300 runs, ~8 min quiet) is
#: `TELETHERM_FULL_SWEEP=1`, or tools/compare_delay.py, which also reports Q2 and stability.
SHORT_SWEEP = ("copper", "granite", "glass", "nylon", "pine", "polystyrene_foam")


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", DELAYS_S)
def test_every_scheme_every_material_stays_in_limits(delay_s: float) -> None:
    from drivers.sim.materials import MATERIALS

    full = os.environ.get("TELETHERM_FULL_SWEEP") == "1"
    materials = [m for m in MATERIALS if m != "skin" and (full or m in SHORT_SWEEP)]
    assert full or len(materials) == len(SHORT_SWEEP)  # the names are the catalogue's
    for coupling in REMOTE_COUPLINGS:
        for material in materials:
            res, _ = run(coupling, delay_s, material=material, guard=coupling != MODEL_MEDIATED)
            assert_in_limits(res)
