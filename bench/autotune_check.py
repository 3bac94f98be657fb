"""Identify a perturbed simulator, auto-tune from the profile, compare with the sweep's gains.

    .venv/bin/python bench/autotune_check.py [--seed 4] [--perturb 0.3] [--jobs 2]

1. A plant with every station parameter drawn within +-perturb of nominal (drivers/sim/station.py
   PLANT_KEYS, seeded) is identified exactly as `teletherm identify-plant --perturb` does
   (60 s excitation, server/tuning/excitation.py + fit.py): prints each parameter's error.
2. `server.tuning.proposal.propose` on the identified profile: the gains per scheme.
3. For every scheme and every catalogue material, `server.control.offline.run_scenario` (the real
   loop, supervisor included) on the *perturbed* plant, once with the shipped sweep-chosen
   DEFAULT_GAINS (bench/gain_sweep.py) and once with the proposal: finger 34 C, object 22 C,
   contact 1 s .. 9 s, 11 s at 1 kHz. Q2 = contact-induced heat drawn from the finger in the
   first 2 s of contact (tools/compare_couplings.py's definition, baseline over the 0.1 s before
   contact removed); settling = server.control.metrics' settling_s (|T_display - T_robot| inside
   max(0.25 C, 10 % of its peak) for good). Prints both, their ratios, and stability.

Deterministic (fixed seeds); ~3-6 min on 2 cores.
"""

from __future__ import annotations

import argparse
import math
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from drivers.base import Side
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import Plant, PlantConfig
from drivers.sim.station import config_from_plant_values, config_from_station, plant_values
from server.control.offline import Scenario, run_scenario
from server.control.schemes import COUPLINGS, make_controller
from server.tuning.excitation import ExcitationPlan, run_excitation
from server.tuning.fit import fit_side
from server.tuning.profile import build_profile
from server.tuning.proposal import propose

MATERIAL_NAMES = tuple(m for m in MATERIALS if m != "skin")
CONTACT_S, RELEASE_S, END_S, BASELINE_S = 1.0, 9.0, 11.0, 0.1
Q2_MIN_J = 0.05


def perturbed(seed: int, perturb: float) -> tuple[PlantConfig, dict[str, float]]:
    rng = np.random.default_rng(seed)
    truth = {
        k: v * float(rng.uniform(1 - perturb, 1 + perturb))
        for k, v in plant_values(PlantConfig()).items()
    }
    return config_from_plant_values(truth), truth


def one(args: tuple[str, str, dict[str, Any] | None, bool, PlantConfig]) -> dict[str, Any]:
    coupling, material, gains, tuned, cfg = args
    sc = Scenario(
        coupling=coupling,
        material=material,
        object_temp_c=22.0,
        finger_temp_c=34.0,
        contact_at_s=CONTACT_S,
        release_at_s=RELEASE_S,
        duration_s=END_S,
    )
    ctl = make_controller(coupling, rate_hz=sc.rate_hz, gains=gains)
    res = run_scenario(sc, controller=ctl, plant_config=cfg)
    c = res.columns
    t = c["t_s"]
    k0, k2 = int(np.searchsorted(t, CONTACT_S)), int(np.searchsorted(t, CONTACT_S + 2.0))
    kb = int(np.searchsorted(t, CONTACT_S - BASELINE_S))
    dt = float(t[1] - t[0])
    phi = c["phi_master_true_w"]
    q2 = float(np.sum(phi[k0:k2] - np.mean(phi[kb:k0])) * dt)
    s = res.summary()
    return {
        "coupling": coupling,
        "material": material,
        "tuned": tuned,
        "q2_j": q2,
        "settling_s": s.get("settling_s"),
        "stable": bool(s["stable"]),
        "safety_events": s["safety_events"],
        "why": s.get("divergence") or "",
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--perturb", type=float, default=0.3)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--coupling", choices=COUPLINGS, action="append")
    parser.add_argument("--method", choices=("margin", "matched", "sweep"), default="margin")
    parser.add_argument(
        "--reference",
        help="the reference gains, JSON {coupling: {loop: gains}} (bench/gain_sweep.py "
        "--station TRUTH --json-out: the sweep on the perturbed rig); default the shipped ones",
    )
    args = parser.parse_args()
    reference: dict[str, Any] = {}
    if args.reference:
        import json

        with open(args.reference) as fh:
            reference = json.load(fh)
    couplings = args.coupling or list(COUPLINGS)
    t0 = time.perf_counter()
    cfg, truth = perturbed(args.seed, args.perturb)
    board = SimBoard(Plant(cfg.with_(finger_present=False), seed=args.seed))
    board.connect()
    plan = ExcitationPlan(seed=args.seed)
    rec = run_excitation(board, plan)
    fits = {s.value: fit_side(s.value, rec.sides[s].arrays(), rec.rate_hz) for s in Side}
    profile = build_profile(fits, plan, "sim", rec.probe)
    print(f"identification ({time.perf_counter() - t0:.0f} s): usable={profile['usable']}")
    for key, true in truth.items():
        errs = [100 * (fits[s].values[key] / true - 1) for s in ("master", "slave")]
        ses = [100 * fits[s].stderr_rel[key] for s in ("master", "slave")]
        print(f"  {key:28} true {true:9.4g}  error master {errs[0]:+5.1f} % (se {ses[0]:.1f})"
              f"  slave {errs[1]:+5.1f} % (se {ses[1]:.1f})")  # fmt: skip
    t1 = time.perf_counter()
    proposal = propose(config_from_station(profile), method=args.method, jobs=args.jobs)
    print(f"proposal ({time.perf_counter() - t1:.0f} s):")
    for scheme in couplings:
        e = proposal["schemes"][scheme]
        print(f"  {scheme}: " + ", ".join(
            f"{loop} kp {g['kp']:.4g} ki {g['ki']:.4g} (GM {e['margins'][loop]['gain_margin']:.3g},"
            f" PM {e['margins'][loop]['phase_margin_deg']:.0f})" for loop, g in e["gains"].items()
        ) + f"; bilateral x{e['bilateral']['scale']:.3g}")  # fmt: skip
    jobs = [
        (c, m, g, tuned, cfg)
        for c in couplings
        for m in MATERIAL_NAMES
        for g, tuned in ((reference.get(c), False), (proposal["schemes"][c]["gains"], True))
    ]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(one, jobs))
    by = {(r["coupling"], r["material"], r["tuned"]): r for r in rows}
    print(f"\nruns ({len(rows)}, {time.perf_counter() - t1:.0f} s); ratio = tuned / sweep")
    worst: dict[str, tuple[float, float, int]] = {}
    for c in couplings:
        print(f"== {c}\n  {'material':17} {'Q2 sweep':>9} {'tuned':>9} {'ratio':>6}  "
              f"{'settle sweep':>12} {'tuned':>7} {'ratio':>6}  stable sweep/tuned")  # fmt: skip
        wq = ws = 0.0
        bad = 0
        for m in MATERIAL_NAMES:
            a, b = by[(c, m, False)], by[(c, m, True)]
            # Q2 near 0 (a slow object, a flux-master scheme) is the baseline's noise: its ratio
            # means nothing, so it is judged only where the reference draws >= Q2_MIN_J
            rq = b["q2_j"] / a["q2_j"] if abs(a["q2_j"]) >= Q2_MIN_J else math.nan
            sa, sb = a["settling_s"], b["settling_s"]
            rs = sb / sa if sa and sb is not None and sa is not None else math.nan
            wq = max(wq, abs(rq - 1)) if math.isfinite(rq) else wq
            ws = max(ws, abs(rs - 1)) if math.isfinite(rs) else ws
            bad += not b["stable"] or b["safety_events"] > 0
            print(f"  {m:17} {a['q2_j']:9.3f} {b['q2_j']:9.3f} {rq:6.2f}  {sa or math.nan:12.2f}"
                  f" {sb or math.nan:7.2f} {rs:6.2f}  {a['stable']!s:5}/{b['stable']!s:5}"
                  f" {b['why'][:40]}")  # fmt: skip
        worst[c] = (wq, ws, bad)
    print(f"\nsummary (worst |ratio - 1| over materials, Q2 where the reference's >= {Q2_MIN_J} J;"
          " unstable or safety-event runs, tuned):")  # fmt: skip
    for c, (wq, ws, bad) in worst.items():
        print(f"  {c:24} Q2 {100 * wq:5.1f} %  settling {100 * ws:5.1f} %  bad {bad}")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
