"""What the contact transient can tell: the Cramer-Rao accuracy of material identification.

For each contact the bench draws (bench/identification_eval.py: the catalogue x object and finger
temperatures x contact resistances x schemes x loop rates), this runs the same simulated touch with
the sensors' noise switched off, linearises the estimator's own contact model there
(server.identification.estimator, eq. 2: y = T0 + R q + w A[q], c dy/dt = m - q) and computes the
Fisher information of (R, log w, T0) for the simulator's real noise: the thermocouple's 0.02 C rms
plus its 0.01 C quantisation (step^2/12), the flux sensor's 2 uV / 1.5 uV/(W/m^2) = 1.33 W/m^2 rms,
every sample its own data point, and the estimator's priors (T0 25 +- 12 C, R from the station
calibration). The inverse gives sd(log e), the Cramer-Rao bound (with priors: the Bayesian one, Van
Trees 1968, sec. 2.4.3).

The touch instant is taken as known exactly (the real identifier knows it only to within a sample
period) and the model as exact. From sd(log e) = s, an identifier that gets an unbiased Gaussian
estimate x ~ N(log e_true, s^2) and decides optimally (Bayes, uniform prior over the catalogue,
each object exactly its catalogue value) names the material right with probability P(x nearer
log e_true than any other catalogue value), and the group right with
P(argmax_g sum_{m in g} N(x; log e_m, s^2) = true group). Averaged over the contacts these are the
accuracies of an efficient estimator on the same contacts. They are not strict bounds: where the
likelihood is far from Gaussian (T0 trading with e) a prior-informed, non-Gaussian posterior does
a few points better on some contacts, worse on others; measured accuracies land within ~5 points
of them (docs/identification.md). What they show is where the information is: which rates,
schemes and declarations make a target reachable.

    .venv/bin/python bench/identification_limits.py --per-material 16 --seed 1
    .venv/bin/python bench/identification_limits.py --per-material 16 --object-temp-sd 0.5

`--object-temp-sd K` gives the estimator a prior on T0 centred on the truth with that sd (an
object temperature the lab measures, e.g. objects resting at a logged room temperature).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import math
import sys
import time
from collections import defaultdict
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from identification_eval import OBJECTS, RATES, SCHEMES, Case, calibrate, draw_cases, run_contact

from drivers.sim.materials import MATERIALS
from drivers.sim.sensors import HeatFluxSensor, ThermocoupleT
from server.identification.classifier import OBJECT_GROUPS
from server.identification.estimator import (
    FitProblem,
    IdentificationError,
    Noise,
    SensorModel,
    Window,
    bin_contact,
    estimate,
)

WINDOW_S = 0.95  # the identifier's deadline (server.identification.online.DecisionRule)

_TC = ThermocoupleT()
_FS = HeatFluxSensor()
NOISE = Noise(
    temp_c=math.sqrt(_TC.noise_c**2 + _TC.resolution_c**2 / 12.0),
    flux_w_m2=math.hypot(_FS.noise_w, _FS.resolution_w / math.sqrt(12.0)) / _FS.area_m2,
)

_NAMES = [m.name for m in OBJECTS]
_LOG_E = np.array([math.log(m.effusivity) for m in OBJECTS])
_GROUP_OF = np.array([OBJECT_GROUPS.index(m.group) for m in OBJECTS])


def fisher_sd_log_e(case: Case, model: SensorModel, temp_sd_c: float | None) -> float:
    """sd(log e), the Cramer-Rao bound, of one contact (inf: the contact carries no information)."""
    out = run_contact(case, None, record=True, noise_free=True)
    t, temp, flux, _ = (np.array(c, dtype=float) for c in zip(*out["rows"], strict=True))
    touch = float(out["touch_s"])
    if temp_sd_c is not None:
        model = replace(model, temp_prior_c=case.object_c, temp_prior_sd_c=temp_sd_c)
    model = replace(model, noise_floor_c=0.0)
    keep = t <= touch + WINDOW_S + 1e-9
    t, temp, flux = t[keep], temp[keep], flux[keep]
    try:
        # The linearisation point: the model's own best fit to the noise-free transient.
        est = estimate(t, temp, flux, touch, model, Window(0.0, WINDOW_S, 1e-6), NOISE)
        data = bin_contact(t, temp, flux, touch, Window(0.0, WINDOW_S, 1e-6), model)
        prob = FitProblem(data, model, Window(0.0, WINDOW_S, 1e-6), NOISE)
    except IdentificationError:
        return math.inf
    x = np.array([est.r_series_m2k_w, math.log(est.w_mean), est.temp_c])
    steps = np.array([max(1e-3 * x[0], 1e-8), 1e-4, 1e-4])
    base = prob.full(*x)
    jac = np.empty((base.size, 3))
    for j in range(3):
        xj = x.copy()
        xj[j] += steps[j]
        jac[:, j] = (prob.full(*xj) - base) / steps[j]
    try:
        cov = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return math.inf
    return math.sqrt(cov[1, 1]) if cov[1, 1] > 0 else math.inf


def bayes_accuracy(material: str, sd: float) -> tuple[float, float]:
    """(P material right, P group right) for the optimal decision on x ~ N(log e_true, sd^2)."""
    k = _NAMES.index(material)
    if not math.isfinite(sd):
        return 1.0 / len(_NAMES), float(np.mean(np.equal(_GROUP_OF, _GROUP_OF[k])))
    x = _LOG_E[k] + sd * np.linspace(-7.0, 7.0, 4001)
    px = np.exp(-0.5 * ((x - _LOG_E[k]) / sd) ** 2)
    px /= px.sum()
    like = np.exp(-0.5 * ((x[:, None] - _LOG_E[None, :]) / sd) ** 2)
    p_material = float(px @ (np.argmax(like, axis=1) == k))
    by_group = np.stack(
        [like[:, np.equal(_GROUP_OF, g)].sum(axis=1) for g in range(len(OBJECT_GROUPS))]
    )
    p_group = float(px @ (np.argmax(by_group, axis=0) == _GROUP_OF[k]))
    return p_material, p_group


def _phi(z: float) -> float:
    """Standard normal CDF (inf-safe)."""
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


def _one(args: tuple[Case, SensorModel, float | None]) -> dict[str, Any]:
    case, model, temp_sd = args
    sd = fisher_sd_log_e(case, model, temp_sd)
    p_mat, p_grp = bayes_accuracy(case.material, sd)
    return {"case": case, "sd": sd, "p_material": p_mat, "p_group": p_grp}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-material", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--min-contrast", type=float, default=5.0, help="K")
    ap.add_argument("--object-temp-sd", type=float, default=None, help="K: a known T0")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    model = calibrate(rng).model  # same draws as identification_eval.py: same contacts
    cases = draw_cases(args.per_material, rng)
    work = [(c, model, args.object_temp_sd) for c in cases]
    with Pool(args.jobs) as pool:
        rows = pool.map(_one, work, chunksize=4)
    strong = [r for r in rows if abs(r["case"].finger_c - r["case"].object_c) >= args.min_contrast]
    non_metal = [r for r in strong if MATERIALS[r["case"].material].group != "metal"]
    hint = (
        "T0 unknown (prior 25 +- 12 C)"
        if args.object_temp_sd is None
        else f"T0 known +- {args.object_temp_sd:g} K"
    )
    print(
        f"Cramer-Rao accuracy, {len(strong)} contacts with |dT| >= {args.min_contrast:g} K"
        f" of {len(rows)},"
        f" {hint}, data to {WINDOW_S} s, touch instant exact ({time.perf_counter() - t0:.0f} s)"
    )

    def mean(rs: list[dict[str, Any]], key: str) -> float:
        return float(np.mean([r[key] for r in rs])) if rs else math.nan

    print(f"  group accuracy ~ {mean(strong, 'p_group'):.3f}")
    print(f"  individual non-metals ~ {mean(non_metal, 'p_material'):.3f}")
    print(f"  individual, all ~ {mean(strong, 'p_material'):.3f}")
    for title, key in (("rate", "rate_hz"), ("scheme", "scheme")):
        cells: dict[Any, list[dict[str, Any]]] = defaultdict(list)
        for r in strong:
            cells[getattr(r["case"], key)].append(r)
        order = RATES if key == "rate_hz" else SCHEMES
        print(f"  by {title}:")
        for k in order:
            rs = cells.get(k, [])
            nm = [r for r in rs if MATERIALS[r["case"].material].group != "metal"]
            label = f"{k:g} Hz" if key == "rate_hz" else str(k)
            print(
                f"    {label:24s} n={len(rs):3d} group ~ {mean(rs, 'p_group'):.3f}"
                f"  non-metals ~ {mean(nm, 'p_material'):.3f}"
                f"  median sd(log e) {np.median([r['sd'] for r in rs]) * 100:.1f} %"
            )
    by_group: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in strong:
        by_group[MATERIALS[r["case"].material].group].append(r)
    print(
        "  group accuracy by group: "
        + ", ".join(f"{g} {mean(by_group[g], 'p_group'):.2f}" for g in OBJECT_GROUPS)
    )

    def within_20(rs: list[dict[str, Any]]) -> float:
        """P(|e_hat/e - 1| <= 20 %) for x ~ N(log e, sd^2), averaged."""
        lo, hi = math.log(0.8), math.log(1.2)
        return float(
            np.mean([_phi(hi / r["sd"]) - _phi(lo / r["sd"]) if r["sd"] > 0 else 1.0 for r in rs])
        )

    print(
        "  P(effusivity within 20 %) by group: "
        + ", ".join(f"{g} {within_20(by_group[g]):.2f}" for g in OBJECT_GROUPS)
    )
    print(
        "  median sd(log e) by group: "
        + ", ".join(
            f"{g} {np.median([r['sd'] for r in by_group[g]]) * 100:.1f} %" for g in OBJECT_GROUPS
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
