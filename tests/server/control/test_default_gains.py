"""Regression guard: the shipped default gains stay stable on the catalogue's extremes.

bench/gain_sweep.py chose DEFAULT_GAINS over all 15 materials (and `--verify` checks all of
them); this short form runs copper - the highest effusivity, where the sweep's first failure
always was - through `teletherm simulate`'s own runner, in the sweep's scenario (contact 1-9 s:
the drift criterion is judged at the end of contact, and the slow flux-master laws are still
settling after a 6 s contact), so a change of the plant or the controllers that breaks a default
shows up here.
"""

from __future__ import annotations

import pytest

from server.control.offline import Scenario, run_scenario
from server.control.schemes import COUPLINGS


@pytest.mark.slow
@pytest.mark.parametrize("coupling", COUPLINGS)
def test_default_gains_are_stable_on_copper(coupling: str) -> None:
    sc = Scenario(
        coupling=coupling,
        material="copper",
        object_temp_c=22.0,
        contact_at_s=1.0,
        release_at_s=9.0,
        duration_s=10.0,
    )
    s = run_scenario(sc).summary()
    assert s["stable"], s["divergence"]
    assert s["safety_events"] == 0, s["safety_event_list"]
    assert s["display_temp_min_c"] >= 15.0 and s["display_temp_max_c"] <= 43.0
