"""The gain sweep as a tuner (server/tuning/sweep.py; `autotune --method sweep`): on a small
grid and two objects (copper, where the flux-master schemes drift, and pine), the stability rule
rejects the best-scoring point, the choice has the gain margin, and the proposal applies it."""

from __future__ import annotations

from typing import Any

import pytest

from server.control.pid import PIDGains
from server.control.schemes import COUPLINGS, DEFAULT_GAINS
from server.tuning.proposal import propose
from server.tuning.sweep import SweepResult, SweepSpec, sweep
from tests.server.tuning.boards import perturbed_config

# flux-flux from the shipped grid's middle to twice its top: 0.4 A/W drifts on copper
SPEC = SweepSpec(materials=("copper", "pine"), temp_kp=(0.5, 1.0), flux_kp=(0.05, 0.1, 0.2, 0.4))


@pytest.fixture(scope="module")
def flux_flux() -> SweepResult:
    return sweep("flux-flux", spec=SPEC)


def test_the_choice_is_stable_everywhere_with_its_gains_doubled(flux_flux: SweepResult) -> None:
    rows = flux_flux.rows
    assert len(rows) == 16 and all(r.materials == 2 for r in rows)
    unstable = [r for r in rows if r.stable_count < r.materials]
    assert unstable, "the grid was meant to reach gains that drift on copper"
    assert all("copper" in r.first_failure for r in unstable)
    assert flux_flux.chosen is not None and flux_flux.note == ""
    chosen = next(r for r in rows if (r.master, r.slave) == (flux_flux.chosen.master,
                                                             flux_flux.chosen.slave))  # fmt: skip
    assert chosen.margin_ok and chosen.stable_count == chosen.materials
    # doubled = the grid's next point in both loops, itself stable on every object
    doubled = next(
        r for r in rows if r.master.kp == 2 * chosen.master.kp and r.slave.kp == 2 * chosen.slave.kp
    )
    assert doubled.stable_count == doubled.materials
    # lowest score among the points with the margin, and not the lowest score overall: the
    # stability rule is what chose it
    assert chosen.score == min(r.score for r in rows if r.margin_ok)
    assert min(r.score for r in rows) < chosen.score
    assert flux_flux.ranked()[0] == flux_flux.chosen  # the real-loop check tries it first
    assert flux_flux.chosen_gains() == {
        "master_flux": flux_flux.chosen.master,
        "slave_flux": flux_flux.chosen.slave,
    }


def test_the_other_loops_run_at_the_base_given() -> None:
    base = {"master_temp": PIDGains(kp=0.3, ki=0.2), "slave_temp": PIDGains(kp=0.2, ki=0.1)}
    small = SweepSpec(materials=("pine",), flux_kp=(0.05,))
    res = sweep("flux-flux", spec=small, base=base)
    assert res.base["master_temp"] == base["master_temp"]
    assert res.base["slave_temp"] == base["slave_temp"]
    # the neutral hold before contact runs on master_temp: another gain, another trajectory
    other = sweep("flux-flux", spec=small, base={"master_temp": PIDGains(kp=2.0, ki=2.0)})
    assert other.rows[0].score != res.rows[0].score


@pytest.mark.parametrize(
    "bad",
    [
        {"materials": ("unobtainium",)},
        {"materials": ()},
        {"temp_kp": (0.5, 0.75)},  # not factor 2: "doubled" would not be the next point
        {"flux_kp": (0.1, 0.05)},
        {"flux_kp": (0.0, 0.0)},
    ],
)
def test_a_grid_without_factor_two_steps_or_unknown_objects_is_refused(
    bad: dict[str, Any],
) -> None:
    with pytest.raises(ValueError, match="sweep"):
        SweepSpec(**bad)


@pytest.mark.slow  # four small sweeps, their choices in the real loop, and one sweep more
def test_the_proposal_applies_each_schemes_sweep_choice_once_the_real_loop_holds_it() -> None:
    cfg, _ = perturbed_config(5, 0.3)
    spec = SweepSpec(materials=("copper",), temp_kp=(0.5, 1.0), flux_kp=(0.05, 0.1))
    p = propose(cfg, method="sweep", steps=False, sweep_spec=spec)
    assert p["method"] == "sweep" and set(p["schemes"]) == set(COUPLINGS)
    for scheme, entry in p["schemes"].items():
        info = entry["sweep"]
        assert info["chosen"] and info["grid_points"] == 4, (scheme, info)
        # the proposed pair is the first tried that held in the real loop; those before failed
        *failed, held = info["tried"]
        assert held["real_loop_failures"] == [] and all(t["real_loop_failures"] for t in failed)
        for loop, g in held["gains"].items():
            assert entry["gains"][loop] == g and entry["method"][loop] == "sweep", loop
        assert entry["bilateral"]["scale_applied"] is False
        assert entry["apply"]["body"] == {"coupling": scheme, "gains": entry["gains"]}
    # one scheme's sweep redone as the check: the first point tried is its best, and the
    # neutral regulation (slave_temp, outside contact) is the shipped one the sweep ran with
    entry = p["schemes"]["temperature-flux"]
    res = sweep("temperature-flux", cfg, None, spec)
    assert entry["sweep"]["tried"][0]["gains"] == {
        k: g.as_dict() for k, g in res.pair(res.ranked()[0]).items()
    }
    assert entry["method"]["slave_temp"] == "shipped"
    assert entry["gains"]["slave_temp"] == DEFAULT_GAINS["temperature-flux"].slave_temp.as_dict()


@pytest.mark.slow  # two 11 s contacts in the real loop
def test_the_real_loop_check_rejects_a_drifting_pair_and_keeps_the_shipped_one() -> None:
    from drivers.sim.plant import PlantConfig
    from server.tuning.verify import run_one

    shipped = DEFAULT_GAINS["flux-flux"]
    keep = run_one("flux-flux", "copper", {"master_flux": shipped.master_flux}, PlantConfig())
    assert keep.ok and keep.why == "", keep
    hot = {"master_flux": PIDGains(kp=0.4, ki=2.0), "slave_flux": PIDGains(kp=0.05, ki=0.25)}
    drift = run_one("flux-flux", "copper", hot, PlantConfig())
    assert not drift.ok and drift.why, drift


def test_without_a_gain_margin_the_most_stable_neighbourhood_is_chosen_and_ranked_first() -> None:
    """The grid's rule where no point survives its gains doubled (flux-temperature on a
    +-30 % rig, bench/autotune_check.py): most stable neighbours first, then the score — and
    `ranked`, which the real-loop check walks, agrees with the choice."""
    from server.tuning.sweep import SweepRow

    def row(m: float, s: float, score: float, nb: int, stable: bool = True) -> SweepRow:
        return SweepRow(PIDGains(kp=m, ki=m), PIDGains(kp=s, ki=s), 2 if stable else 1, 2,
                        False, score, 0.5, "" if stable else "copper: drift", nb)  # fmt: skip

    rows = [row(1, 1, 1.46, 2), row(1, 2, 1.37, 1), row(2, 2, 1.11, 0), row(2, 1, 0.9, 3, False)]
    res = SweepResult("flux-temperature", "master_flux", "slave_temp", rows, None, None)
    order = [(p.master.kp, p.slave.kp) for p in res.ranked()]
    assert order == [(1, 1), (1, 2), (2, 2)]  # the unstable best score is never ranked
