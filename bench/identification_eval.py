"""Material identification on the real simulator: confusion matrix, accuracy by group,
effusivity error, time to decision. Prints the figures; `--plots DIR` writes the pictures that
docs/identification.md shows.

Each contact runs the whole product path: `Plant` behind `SimBoard` (1 ms physics steps), the loop
at `rate_hz` reading both sides, the coupling controller (`make_controller`, or "none" = open
loop) commanding them, and `OnlineIdentifier` fed the slave's samples; the object is touched after
1 s and the first identification event is the answer. Drawn per contact (seeded): object
temperature U(10, 40) C, robot-finger temperature U(29, 35) C (the neutral zone the controllers
hold it in before contact; the open-loop plant starts there too), object contact resistance
log-U(2e-4, 2e-3) m^2 K/W (REFERENCES sec. 1: 1e-4..3e-3), coupling scheme, loop rate
(100/250/1000 Hz) and noise seed.

Held out: the station is first calibrated (`calibration.fit_calibration`) on three known objects
(aluminum, glass, acrylic) at 22 C with the finger at 32 C and seeds 9000+; evaluation contacts use
seeds from 0 and other temperatures. Contacts whose finger-object contrast |dT| is under
`--min-contrast` (default 5 K) carry almost no information (zero flux at dT = 0): they are
reported separately, not mixed into the headline accuracies.

    .venv/bin/python bench/identification_eval.py --quick          # CI: ~1 contact/material
    .venv/bin/python bench/identification_eval.py --per-material 30 --plots docs/img
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # ~100 x 100 matrices: threads only contend

import argparse
import json
import math
import sys
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.base import Side
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import Plant, PlantConfig
from drivers.sim.sensors import HeatFluxSensor, ThermocoupleT
from server.control.schemes import COUPLINGS, make_controller
from server.identification.calibration import (
    CalibrationContact,
    StationCalibration,
    fit_calibration,
)
from server.identification.classifier import (
    CALIBRATED_REL_SD,
    OBJECT_GROUPS,
    Classifier,
    catalogue_library,
)
from server.identification.estimator import SensorModel
from server.identification.online import ObjectTemperature, OnlineIdentifier

SCHEMES = ("none", *COUPLINGS)
RATES = (100.0, 250.0, 1000.0)
OBJECTS = [m for m in MATERIALS.values() if m.group != "tissue"]
PRE_S = 1.0
POST_S = 1.2


@dataclass(frozen=True)
class Case:
    material: str
    object_c: float
    finger_c: float
    rc_m2k_w: float
    scheme: str
    rate_hz: float
    seed: int


def run_contact(
    case: Case, ident: OnlineIdentifier | None, record: bool = False, noise_free: bool = False
) -> dict[str, Any]:
    """One touch through SimBoard + controller; returns the event (or None) and the samples.

    `noise_free` turns the sensors' noise and quantisation off (bench/identification_limits.py
    linearises the model there)."""
    mat = MATERIALS[case.material]
    sensors: dict[str, Any] = {}
    if noise_free:
        sensors = {
            "thermocouple": ThermocoupleT(noise_c=0.0, resolution_c=0.0),
            "flux_sensor": HeatFluxSensor(noise_v=0.0, lsb_v=0.0),
        }
    cfg = PlantConfig(
        material=mat,
        object_temp_c=case.object_c,
        robot_temp_c=case.finger_c,
        display_temp_c=case.finger_c,
        object_contact_resistance_m2k_per_w=case.rc_m2k_w,
        **sensors,
    )
    board = SimBoard(Plant(cfg, seed=case.seed), step_s=1e-3, watchdog_s=None)
    board.connect()
    ctl = make_controller(case.scheme, rate_hz=case.rate_hz, neutral_c=case.finger_c)
    dt = 1.0 / case.rate_hz
    n_pre, n_post = round(PRE_S * case.rate_hz), round(POST_S * case.rate_hz)
    event, t_event, touch_s = None, math.nan, math.nan
    ident_cpu_s = 0.0  # CPU time spent inside the identifier (all its checks and fits)
    rows: list[tuple[float, float, float, bool]] = []
    for k in range(n_pre + n_post):
        now = k * dt
        if k == n_pre:
            # Touch at a random instant inside the last sample period (1 ms physics steps).
            touch_s = now - dt * float(np.random.default_rng(case.seed).uniform(0.0, 1.0))
            board.advance_to(touch_s)
            touch_s = board.plant.time_s
            board.touch(mat, case.object_c)
        readings = board.read(now)
        master, slave = readings[Side.MASTER], readings[Side.SLAVE]
        cmd_m, cmd_s = ctl.update(master, slave)
        board.command({Side.MASTER: cmd_m, Side.SLAVE: cmd_s})
        if record:
            rows.append((now, slave.face_temp_c, slave.flux_w, slave.contact))
        if ident is not None and event is None:
            cpu0 = time.process_time()
            event = ident.feed(now, slave.face_temp_c, slave.flux_w, slave.contact)
            ident_cpu_s += time.process_time() - cpu0
            if event is not None:
                t_event = now
                if not record:
                    break
    board.close()
    return {
        "event": event,
        "decision_s": t_event - touch_s,
        "rows": rows,
        "touch_s": touch_s,
        "ident_cpu_s": ident_cpu_s,
    }


def calibrate(rng: np.random.Generator) -> StationCalibration:
    """Touch three known objects (held-out seeds, one temperature pair), fit the station."""
    contacts = []
    for k, name in enumerate(("aluminum", "glass", "acrylic", "aluminum", "glass", "acrylic")):
        rc = float(np.exp(rng.uniform(math.log(2e-4), math.log(2e-3))))
        case = Case(name, 22.0, 32.0, rc, "none", 1000.0, 9000 + k)
        out = run_contact(case, None, record=True)
        t, temp, flux, _ = (np.array(c) for c in zip(*out["rows"], strict=True))
        # Contact instant as the online identifier sees it: the switch's first sample minus its
        # debounce (the station's known switch delay).
        on = np.flatnonzero(np.array([r[3] for r in out["rows"]]))
        tc = float(t[on[0]]) - SensorModel().switch_delay_s
        contacts.append(
            CalibrationContact(t, temp, flux, tc, MATERIALS[name].effusivity, f"{name}-{k}")
        )
    return fit_calibration("sim", contacts)


def draw_cases(per_material: int, rng: np.random.Generator) -> list[Case]:
    cases = []
    seed = 0
    for mat in OBJECTS:
        for _ in range(per_material):
            cases.append(
                Case(
                    material=mat.name,
                    object_c=round(float(rng.uniform(10.0, 40.0)), 2),
                    finger_c=round(float(rng.uniform(29.0, 35.0)), 2),
                    rc_m2k_w=float(np.exp(rng.uniform(math.log(2e-4), math.log(2e-3)))),
                    scheme=str(rng.choice(SCHEMES)),
                    rate_hz=float(rng.choice(RATES)),
                    seed=seed,
                )
            )
            seed += 1
    return cases


def summarise(results: list[dict[str, Any]], min_contrast: float) -> dict[str, Any]:
    """Accuracies (strong-contrast contacts), effusivity errors, decision times."""
    strong = [r for r in results if abs(r["finger_c"] - r["object_c"]) >= min_contrast]
    weak = [r for r in results if r not in strong]

    def acc(rows: list[dict[str, Any]], key: str) -> float:
        return float(np.mean([r[key] for r in rows])) if rows else math.nan

    by_group: dict[str, list[dict[str, Any]]] = defaultdict(list)
    by_material: dict[str, list[dict[str, Any]]] = defaultdict(list)
    by_scheme: dict[str, list[dict[str, Any]]] = defaultdict(list)
    by_rate: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in strong:
        by_group[r["group"]].append(r)
        by_material[r["material"]].append(r)
        by_scheme[r["scheme"]].append(r)
        by_rate[str(int(r["rate_hz"]))].append(r)
    non_metal = [r for r in strong if r["group"] != "metal"]
    # Thermal look-alikes: materials whose catalogue effusivities are within 12 % (oak/PVC,
    # pine/rubber, marble/granite) cannot be told apart by any contact transient.
    for r in results:
        best = MATERIALS.get(r["best"])
        r["lookalike_ok"] = bool(
            best is not None and abs(math.log(best.effusivity / r["true_e"])) <= math.log(1.12)
        )
    ratios = {
        g: [r["e_ratio"] for r in rows if math.isfinite(r["e_ratio"])]
        for g, rows in by_group.items()
    }
    decision = [r["decision_s"] for r in results if math.isfinite(r["decision_s"])]
    return {
        "n": len(results),
        "n_strong": len(strong),
        "group_accuracy": acc(strong, "group_ok"),
        "material_accuracy": acc(strong, "material_ok"),
        "non_metal_material_accuracy": acc(non_metal, "material_ok"),
        "non_metal_lookalike_accuracy": acc(non_metal, "lookalike_ok"),
        "non_metal_material_by_rate": {
            str(int(rate)): acc([r for r in non_metal if r["rate_hz"] == rate], "material_ok")
            for rate in RATES
        },
        "groups_wood_as_polymer": acc(
            [
                {**r, "ok": r["group_ok"] or {r["group"], r["best_group"]} == {"wood", "polymer"}}
                for r in strong
            ],
            "ok",
        ),
        "weak_contrast_group_accuracy": acc(weak, "group_ok"),
        "n_weak": len(weak),
        "group": {g: acc(rows, "group_ok") for g, rows in sorted(by_group.items())},
        "material": {m: acc(rows, "material_ok") for m, rows in sorted(by_material.items())},
        "scheme_group": {s: acc(rows, "group_ok") for s, rows in sorted(by_scheme.items())},
        "rate_group": {s: acc(rows, "group_ok") for s, rows in sorted(by_rate.items())},
        "effusivity_within_20pct": {
            g: float(np.mean([abs(x - 1) <= 0.2 for x in v])) if v else math.nan
            for g, v in sorted(ratios.items())
        },
        "effusivity_median_abs_error": {
            g: float(np.median([abs(x - 1) for x in v])) if v else math.nan
            for g, v in sorted(ratios.items())
        },
        "ident_cpu_s": {
            str(int(rate)): float(
                np.median([r["ident_cpu_s"] for r in results if r["rate_hz"] == rate])
            )
            for rate in RATES
            if all("ident_cpu_s" in r for r in results)
            and any(r["rate_hz"] == rate for r in results)
        },
        "decision_s": {
            "median": float(np.median(decision)) if decision else math.nan,
            "p90": float(np.percentile(decision, 90)) if decision else math.nan,
            "max": float(np.max(decision)) if decision else math.nan,
            "no_event": len(results) - len(decision),
        },
    }


def declared_temperature(case: Case, sd_c: float | None) -> ObjectTemperature | None:
    """What the experimenter would declare of the object's temperature: the truth read with an
    error of sd `sd_c` (a conditioning plate's or a thermometer's), seeded per contact."""
    if sd_c is None:
        return None
    err = float(np.random.default_rng(10_000 + case.seed).standard_normal())
    return ObjectTemperature(case.object_c + sd_c * err, sd_c)


def evaluate_case(
    case: Case, model: SensorModel, classifier: Classifier, object_temp_sd: float | None = None
) -> dict[str, Any]:
    ident = OnlineIdentifier(model, classifier)
    ident.set_object_temperature(declared_temperature(case, object_temp_sd))
    out = run_contact(case, ident)
    mat = MATERIALS[case.material]
    ev = out["event"] or {"best": "none", "group": "none", "effusivity": None}
    e_est = ev["effusivity"]
    return {
        **asdict(case),
        "group": mat.group,
        "true_e": mat.effusivity,
        "best": ev["best"],
        "best_group": ev["group"],
        "group_probability": ev.get("group_probability"),
        "effusivity": e_est,
        "uncertainty": ev.get("uncertainty"),
        "e_ratio": (e_est / mat.effusivity) if e_est else math.nan,
        "material_ok": ev["best"] == case.material,
        "group_ok": ev["group"] == mat.group,
        "lookalikes": ev.get("lookalikes", []),
        "decision_s": out["decision_s"],
        "ident_cpu_s": out["ident_cpu_s"],
    }


def _evaluate(args: tuple[Case, SensorModel, Classifier, float | None]) -> dict[str, Any]:
    return evaluate_case(*args)


def plots(
    results: list[dict[str, Any]],
    outdir: Path,
    min_contrast: float,
    prefix: str = "",
    note: str = "",
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir.mkdir(parents=True, exist_ok=True)
    strong = [r for r in results if abs(r["finger_c"] - r["object_c"]) >= min_contrast]
    names = [m.name for m in OBJECTS]
    labels = [*names, "unknown"]
    cm = np.zeros((len(names), len(labels)))
    for r in strong:
        j = labels.index(r["best"]) if r["best"] in labels else len(labels) - 1
        cm[names.index(r["material"]), j] += 1
    cm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(9, 7.5))
    ax.imshow(cm, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            if cm[i, j] >= 0.005:
                ax.text(
                    j,
                    i,
                    f"{cm[i, j]:.2f}",
                    ha="center",
                    va="center",
                    fontsize=6,
                    color="white" if cm[i, j] > 0.5 else "black",
                )
    ax.set_xlabel("identified as")
    ax.set_ylabel("touched")
    ax.set_title(
        f"Machine identification, {len(strong)} simulated contacts (|dT| >= {min_contrast:g} K)"
        f"\n{note}",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(outdir / f"{prefix}identification_confusion.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    colors = dict(
        zip(
            OBJECT_GROUPS,
            ("tab:gray", "tab:brown", "tab:blue", "tab:green", "tab:orange"),
            strict=True,
        )
    )
    for g in OBJECT_GROUPS:
        rows = [r for r in strong if r["group"] == g and r["effusivity"]]
        ax.scatter(
            [r["true_e"] for r in rows],
            [min(r["effusivity"], 3e5) for r in rows],
            s=10,
            alpha=0.6,
            label=g,
            color=colors[g],
        )
    x = np.geomspace(20, 1e5, 10)
    ax.plot(x, x, "k-", lw=0.8)
    ax.fill_between(x, 0.8 * x, 1.2 * x, color="k", alpha=0.1, label="+-20 %")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("catalogue effusivity, W s^0.5 m^-2 K^-1")
    ax.set_ylabel("estimated at decision")
    ax.legend(fontsize=8)
    ax.set_title(f"Estimated vs true effusivity\n{note}", fontsize=10)
    fig.tight_layout()
    fig.savefig(outdir / f"{prefix}identification_effusivity.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    dec = [r["decision_s"] for r in results if math.isfinite(r["decision_s"])]
    ax.hist(dec, bins=np.arange(0.3, 1.06, 0.025))
    ax.set_xlabel("time from touch to the identification event, s")
    ax.set_ylabel("contacts")
    fig.tight_layout()
    fig.savefig(outdir / f"{prefix}identification_decision_time.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 contact per material (CI)")
    ap.add_argument("--per-material", type=int, default=12)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--min-contrast", type=float, default=5.0, help="K")
    ap.add_argument("--plots", type=Path, default=None, help="directory for the PNGs")
    ap.add_argument("--json", type=Path, default=None, help="write every contact's result here")
    ap.add_argument("--from-json", type=Path, default=None, help="re-summarise a saved run")
    ap.add_argument(
        "--object-temp-sd",
        type=float,
        default=None,
        help="K: the experimenter declares each object's temperature, read with this error",
    )
    ap.add_argument(
        "--library",
        choices=("handbook", "calibrated"),
        default="handbook",
        help="candidate spread: handbook values (8 %%) or a lab's calibrated objects (2 %%)",
    )
    ap.add_argument("--plot-prefix", default="", help="prefix of the PNG file names")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes")
    args = ap.parse_args(argv)
    if args.from_json:
        results = json.loads(args.from_json.read_text())["contacts"]
        report(results, args)
        return 0
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    cal = calibrate(rng)
    m = cal.model
    print(
        f"calibration (station {cal.station}): flux gain {m.flux_gain:.4f},"
        f" R {m.r_series_m2k_w:.2e}"
        f" +- {m.r_series_sd_m2k_w:.2e} m^2K/W, chi2/point {cal.chi2_per_point:.2f}"
        f" ({time.perf_counter() - t0:.1f} s)"
    )
    rel_sd = CALIBRATED_REL_SD if args.library == "calibrated" else 0.08
    classifier = Classifier(catalogue_library(rel_sd=rel_sd))
    cases = draw_cases(1 if args.quick else args.per_material, rng)
    print(
        f"library: {args.library} (spread {rel_sd:.0%});"
        + (
            " object temperature unknown"
            if args.object_temp_sd is None
            else f" object temperature declared +- {args.object_temp_sd:g} K"
        )
    )
    t1 = time.perf_counter()
    work = [(case, m, classifier, args.object_temp_sd) for case in cases]
    if args.jobs > 1:
        with Pool(args.jobs) as pool:
            results = pool.map(_evaluate, work, chunksize=2)
    else:
        results = [_evaluate(w) for w in work]
    print(f"{len(results)} contacts in {time.perf_counter() - t1:.0f} s ({args.jobs} processes)")
    report(results, args)
    return 0


def report(results: list[dict[str, Any]], args: argparse.Namespace) -> None:
    s = summarise(results, args.min_contrast)
    print(f"{s['n']} contacts; {s['n_strong']} with |dT| >= {args.min_contrast:g} K")
    print(f"group accuracy            {s['group_accuracy']:.3f}")
    print(f"material accuracy (all)   {s['material_accuracy']:.3f}")
    print(f"material acc. non-metals  {s['non_metal_material_accuracy']:.3f}")
    print(f"  within look-alikes (12 %) {s['non_metal_lookalike_accuracy']:.3f}")
    print(f"group acc., wood=polymer  {s['groups_wood_as_polymer']:.3f}")
    print(
        "non-metal material acc. by rate: "
        + ", ".join(f"{k} Hz {v:.2f}" for k, v in s["non_metal_material_by_rate"].items())
    )
    print(f"weak contrast (n={s['n_weak']}) group accuracy {s['weak_contrast_group_accuracy']:.3f}")
    for title, key in (
        ("by group", "group"),
        ("by material", "material"),
        ("group acc. by scheme", "scheme_group"),
        ("group acc. by rate", "rate_group"),
        ("effusivity within 20 %", "effusivity_within_20pct"),
        ("effusivity median |error|", "effusivity_median_abs_error"),
    ):
        print(title + ": " + ", ".join(f"{k} {v:.2f}" for k, v in s[key].items()))
    d = s["decision_s"]
    print(
        f"time to decision: median {d['median']:.2f} s, p90 {d['p90']:.2f} s, max {d['max']:.2f} s,"
        f" no event {d['no_event']}"
    )
    print(
        "identifier CPU per contact, median: "
        + ", ".join(f"{k} Hz {v:.3f} s" for k, v in s["ident_cpu_s"].items())
    )
    confusions = Counter((r["material"], r["best"]) for r in results if not r["material_ok"])
    print(
        "most frequent confusions: "
        + ", ".join(f"{a}->{b} x{n}" for (a, b), n in confusions.most_common(8))
    )
    if args.json and not args.from_json:
        args.json.write_text(json.dumps({"summary": s, "contacts": results}, indent=1))
    if args.plots:
        note = f"{args.library} library, object temperature " + (
            "unknown" if args.object_temp_sd is None else f"declared +- {args.object_temp_sd:g} K"
        )
        plots(results, args.plots, args.min_contrast, args.plot_prefix, note)
        print(f"plots in {args.plots}")


if __name__ == "__main__":
    raise SystemExit(main())
