"""The proposal in the real loop (issue 16 done-when, in short; bench/autotune_check.py runs all
15 materials): on a +-30 % rig, the auto-tuned gains of every scheme hold contact with a metal,
a glass and a foam - the extremes of the catalogue - stable and without a safety event."""

from __future__ import annotations

import pytest

from server.control.offline import Scenario, run_scenario
from server.control.schemes import COUPLINGS, make_controller
from server.tuning.proposal import propose
from tests.server.tuning.boards import perturbed_config


@pytest.mark.slow
def test_tuned_gains_are_stable_in_the_real_loop_on_a_perturbed_rig() -> None:
    cfg, _ = perturbed_config(4, 0.3)
    proposal = propose(cfg, steps=False)
    bad = []
    for coupling in COUPLINGS:
        gains = proposal["schemes"][coupling]["gains"]
        for material in ("copper", "glass", "polystyrene_foam"):
            sc = Scenario(coupling=coupling, material=material, contact_at_s=1.0,
                          release_at_s=9.0, duration_s=11.0, rate_hz=1000.0)  # fmt: skip
            ctl = make_controller(coupling, rate_hz=sc.rate_hz, gains=gains)
            s = run_scenario(sc, controller=ctl, plant_config=cfg).summary()
            if not s["stable"] or s["safety_events"]:
                bad.append(f"{coupling} on {material}: {s.get('divergence')}")
    assert bad == []
