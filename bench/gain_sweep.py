"""Reproducible gain sweep: default gains for each coupling, stable for EVERY catalogue material.

    .venv/bin/python bench/gain_sweep.py            # sweep, print the tables and the choice
    .venv/bin/python bench/gain_sweep.py --verify   # check the shipped DEFAULT_GAINS end to end
    .venv/bin/python bench/gain_sweep.py --station PROFILE --json-out chosen.json
                                                    # the same sweep on a station profile's rig

What it does (deterministic: fixed seeds, no wall clock in the results):

1. For each coupling, a grid of the two local controllers the coupling law uses in contact (master
   loop x slave loop; factor-2 spacing in kp, ki = kp x a fixed ratio): temperature loops kp
   0.125-2 A/K with ki/kp = 1 /s, flux loops kp 0.0125-0.2 A/W with ki/kp = 5 /s; the neutral
   regulation keeps the shipped temperature gains. Every grid point is run against every material
   of the catalogue (objects at 22 C, finger 34 C, ambient 25 C: contact at 1 s, release at 9 s,
   end at 11 s, 1 kHz) on the batched plant (drivers/sim/batch.py: the same physics as Plant, all
   scenarios in one numpy step) with a vectorised copy of the four-channel law (same difference
   equations as server/control/pid.py and fourchannel.py, including the bumpless hand-over) and
   the thermocouple's noise and resolution on the inputs. No supervisor here: the law alone must
   be stable (current limited to +-2.5 A like the controllers).
2. A grid point is *stable* when, for every material, server.control.metrics.transparency says
   `stable` (finite, no divergence in the contact window) and the display stays within 15-43 C.
   It is *chosen* among points whose gains doubled (both loops) are also stable for every
   material (a gain margin of 2), by the lowest score = mean over materials of
   rms_temperature_error_c / 1 C + rms_flux_error_w / 1 W. Where no point has that margin, among
   the points stable for every material, the one with the most stable grid neighbours (each
   loop's gain halved or doubled alone), then the lowest score.
3. `--verify` runs `server.control.offline.run_scenario` (SimBoard + make_controller + Supervisor,
   exactly as `teletherm simulate`) for every coupling and material with the shipped defaults
   and prints stable / safety events / errors for each.

Prints the table it chose from, per coupling. Takes ~1-3 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from drivers.sim.batch import BatchPlant
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import OUTPUTS, PlantConfig
from server.control.limits import NEUTRAL_MAX_C, NEUTRAL_MIN_C
from server.control.metrics import transparency
from server.control.pid import PIDGains
from server.control.schemes import CHANNELS, COUPLINGS, DEFAULT_GAINS

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
CONTACT_S, RELEASE_S, END_S = 1.0, 9.0, 11.0
OBJECT_C = 22.0
DECIMATE = 10  # record at 100 Hz for the metrics
I_MAX = 2.5
MATERIAL_NAMES = tuple(m for m in MATERIALS if m != "skin")
TEMP_KP = (0.125, 0.25, 0.5, 1.0, 2.0)  # A/K
TEMP_KI_RATIO = 1.0  # ki = ratio * kp, 1/s
FLUX_KP = (0.0125, 0.025, 0.05, 0.1, 0.2)  # A/W
FLUX_KI_RATIO = 5.0
LIMITS_C = (15.0, 43.0)

_O = {name: k for k, name in enumerate(OUTPUTS)}

#: A station profile (drivers/sim/station.py) whose rig the sweep runs on; None: the nominal rig.
#: An environment variable so that the worker processes see it too.
STATION_ENV = "TELETHERM_SWEEP_STATION"


def _station_config() -> PlantConfig:
    import os

    path = os.environ.get(STATION_ENV)
    if not path:
        return PlantConfig()
    from drivers.sim.station import load_station

    return load_station(path)


class VecPID:
    """server/control/pid.py's PID over arrays of S loops (same equations, same anti-windup)."""

    def __init__(self, kp: np.ndarray, ki: np.ndarray, kd: np.ndarray, tau: np.ndarray) -> None:
        self.kp, self.ki, self.kd, self.tau = kp, ki, kd, tau
        s = kp.shape
        self.i = np.zeros(s)
        self.d = np.zeros(s)
        self.y_prev = np.full(s, np.nan)

    def update(self, sp: np.ndarray, y: np.ndarray) -> np.ndarray:
        e = sp - y
        p = self.kp * e
        denom = self.tau + DT
        first = np.isnan(self.y_prev)
        d = np.where(
            first, 0.0, (self.tau / denom) * self.d - (self.kd / denom) * (y - self.y_prev)
        )
        i = self.i + self.ki * DT * e
        u = p + i + d
        freeze = ((u > I_MAX) & (e > 0)) | ((u < -I_MAX) & (e < 0))
        i = np.where(freeze, self.i, i)
        u = p + i + d
        self.i, self.d, self.y_prev = i, d, y.copy()
        return np.clip(u, -I_MAX, I_MAX)

    def track(self, out: np.ndarray, sp: np.ndarray, y: np.ndarray) -> None:
        out = np.clip(out, -I_MAX, I_MAX)
        e = sp - y
        self.d = np.zeros_like(e)
        self.i = out - self.kp * e - self.ki * DT * e
        self.y_prev = y.copy()


def _pid(gains: list[PIDGains]) -> VecPID:
    arr = np.array([[g.kp, g.ki, g.kd, g.tau_d_s] for g in gains]).T
    return VecPID(arr[0].copy(), arr[1].copy(), arr[2].copy(), arr[3].copy())


@dataclass(frozen=True)
class Point:
    master: PIDGains
    slave: PIDGains


def loops_of(coupling: str) -> tuple[str, str]:
    ch = CHANNELS[coupling]
    return ("master_temp" if ch.c2 else "master_flux", "slave_temp" if ch.c3 else "slave_flux")


def grid(kind: str) -> list[PIDGains]:
    if kind.endswith("temp"):
        return [PIDGains(kp=k, ki=k * TEMP_KI_RATIO) for k in TEMP_KP]
    return [PIDGains(kp=k, ki=k * FLUX_KI_RATIO) for k in FLUX_KP]


def simulate(coupling: str, points: list[Point]) -> list[dict[str, dict[str, float]]]:
    """Run every point x material on one BatchPlant; metrics per point and material."""
    ch = CHANNELS[coupling]
    m_loop, s_loop = loops_of(coupling)
    base = DEFAULT_GAINS[coupling]
    scen = list(itertools.product(range(len(points)), MATERIAL_NAMES))
    rig = _station_config()
    cfgs = [rig.with_(material=MATERIALS[m], object_temp_c=OBJECT_C) for _, m in scen]
    plant = BatchPlant(cfgs, dt_s=DT)
    tc = cfgs[0].thermocouple
    fs = cfgs[0].flux_sensor
    debounce_k = math.ceil(cfgs[0].contact_switch.debounce_s * RATE_HZ - 1e-9)
    gains = {
        "master_temp": [base.master_temp] * len(scen),
        "master_flux": [base.master_flux] * len(scen),
        "slave_temp": [base.slave_temp] * len(scen),
        "slave_flux": [base.slave_flux] * len(scen),
    }
    gains[m_loop] = [points[p].master for p, _ in scen]
    gains[s_loop] = [points[p].slave for p, _ in scen]
    pids = {name: _pid(g) for name, g in gains.items()}
    rng = np.random.default_rng(0)
    n = len(scen)
    steps = round(END_S * RATE_HZ)
    touch_k, release_k = round(CONTACT_S * RATE_HZ), round(RELEASE_S * RATE_HZ)
    rec = np.empty((math.ceil(steps / DECIMATE), 5, n))
    sp = None
    neutral = 32.0
    i_m = np.zeros(n)
    i_s = np.zeros(n)
    coupled = False
    for k in range(steps):
        if k == touch_k:
            plant.touch(np.ones(n, dtype=bool))
        elif k == release_k:
            plant.release(np.ones(n, dtype=bool))
        y = plant.truth()
        noise = rng.standard_normal((4, n))
        t_m = tc.measure_array(y[:, _O["T_display_c"]], noise[0])
        t_s = tc.measure_array(y[:, _O["T_robot_c"]], noise[1])
        p_m = fs.measure_array(y[:, _O["flux_sensor_master_w"]], noise[2])
        p_s = fs.measure_array(y[:, _O["flux_sensor_slave_w"]], noise[3])
        switch = touch_k + debounce_k <= k < release_k + debounce_k
        if sp is None:
            sp = t_m.copy()
        if switch and not coupled:
            coupled = True
            for name, sign, ref, meas, on in (
                ("master_temp", -1.0, ch.c2 * t_s, t_m, ch.c2),
                ("master_flux", 1.0, ch.c4 * p_s, p_m, ch.c4),
            ):
                if on:
                    pids[name].track(sign * i_m, ref, meas)
            for name, sign, ref, meas, on in (
                ("slave_temp", -1.0, ch.c3 * t_m, t_s, ch.c3),
                ("slave_flux", -1.0, ch.c1 * p_m, p_s, ch.c1),
            ):
                if on:
                    pids[name].track(sign * i_s, ref, meas)
        elif not switch and coupled:
            coupled = False
            sp = t_m.copy()
            pids["master_temp"].track(-i_m, t_m, t_m)
            pids["slave_temp"].track(-i_s, np.clip(t_m, NEUTRAL_MIN_C, NEUTRAL_MAX_C), t_s)
        if coupled:
            i_m = np.zeros(n)
            i_s = np.zeros(n)
            if ch.c2:
                i_m = i_m - pids["master_temp"].update(ch.c2 * t_s, t_m)
            if ch.c4:
                i_m = i_m + pids["master_flux"].update(ch.c4 * p_s, p_m)
            if ch.c3:
                i_s = i_s - pids["slave_temp"].update(ch.c3 * t_m, t_s)
            if ch.c1:
                i_s = i_s - pids["slave_flux"].update(ch.c1 * p_m, p_s)
        else:
            sp = sp + np.clip(neutral - sp, -1.0 * DT, 1.0 * DT)
            i_m = -pids["master_temp"].update(sp, t_m)
            i_s = -pids["slave_temp"].update(np.clip(t_m, NEUTRAL_MIN_C, NEUTRAL_MAX_C), t_s)
        i_m = np.clip(i_m, -I_MAX, I_MAX)
        i_s = np.clip(i_s, -I_MAX, I_MAX)
        if k % DECIMATE == 0:
            rec[k // DECIMATE] = (t_m, t_s, p_m, p_s, np.full(n, float(switch)))
        plant.step(i_m, i_s)
    t = np.arange(rec.shape[0]) * DT * DECIMATE
    out: list[dict[str, dict[str, float]]] = [{} for _ in points]
    for j, (p, material) in enumerate(scen):
        r = rec[:, :, j]
        met = transparency(t, r[:, 0], r[:, 1], r[:, 2], r[:, 3], r[:, 4] > 0.5)
        within = bool(LIMITS_C[0] <= r[:, 0].min() and r[:, 0].max() <= LIMITS_C[1])
        out[p][material] = {
            "stable": float(bool(met["stable"]) and within),
            "rms_t": float(met["rms_temperature_error_c"]),
            "rms_phi": float(met["rms_flux_error_w"]),
            "why": met["divergence"] or ("" if within else "display left 15-43 C"),  # type: ignore[dict-item]
        }
    return out


def sweep(coupling: str) -> tuple[str, str]:
    """Sweep one coupling; returns (printed table, chosen-gains line)."""
    t0 = time.perf_counter()
    m_loop, s_loop = loops_of(coupling)
    gm, gs = grid(m_loop), grid(s_loop)
    points = [Point(a, b) for a in gm for b in gs]
    res = simulate(coupling, points)
    lines = [
        f"== {coupling}: {m_loop} x {slave_name(s_loop)} "
        f"({len(points)} points x {len(MATERIAL_NAMES)} materials, "
        f"{time.perf_counter() - t0:.0f} s)",
        f"{m_loop + ' kp':>16} {s_loop + ' kp':>16}  stable  score  worst rms_T  first failure",
    ]
    index = {
        (a, b): k for k, (a, b) in enumerate(itertools.product(range(len(gm)), range(len(gs))))
    }
    stable_all = [all(v["stable"] for v in r.values()) for r in res]
    scores = [
        float(
            np.mean([v["rms_t"] for v in r.values()]) + np.mean([v["rms_phi"] for v in r.values()])
        )
        for r in res
    ]
    best = None
    fallback: tuple[int, float, int, PIDGains, PIDGains] | None = None
    for (a, b), k in index.items():
        r = res[k]
        n_ok = sum(int(v["stable"]) for v in r.values())
        fail = next((f"{m}: {v['why']}" for m, v in r.items() if not v["stable"]), "")
        margin = index.get((a + 1, b + 1))
        ok_margin = stable_all[k] and margin is not None and stable_all[margin]
        mark = "*" if ok_margin else " "
        worst = max(v["rms_t"] for v in r.values())
        lines.append(
            f"{gm[a].kp:>16g} {gs[b].kp:>16g}  {n_ok:>2}/{len(r)}{mark} {scores[k]:6.3f}"
            f"  {worst:8.3f}     {fail[:60]}"
        )
        if ok_margin and (best is None or scores[k] < scores[best[0]]):
            best = (k, gm[a], gs[b])
        if stable_all[k]:
            around = ((a - 1, b), (a + 1, b), (a, b - 1), (a, b + 1))
            n_nb = sum(stable_all[index[p]] for p in around if p in index)
            key = (-n_nb, scores[k], k, gm[a], gs[b])
            if fallback is None or key[:2] < fallback[:2]:
                fallback = key
    note = ""
    if best is None and fallback is not None:
        best = (fallback[2], fallback[3], fallback[4])
        note = f" (no gain margin of 2; {-fallback[0]} stable neighbours)"
    if best is None:
        choice = f"{coupling}: no grid point is stable for every material"
    else:
        k, a_g, b_g = best
        choice = (
            f"{coupling}: {m_loop}=PIDGains(kp={a_g.kp:g}, ki={a_g.ki:g}), "
            f"{s_loop}=PIDGains(kp={b_g.kp:g}, ki={b_g.ki:g})  score {scores[k]:.3f}{note}"
        )
    lines.append("(* = stable for every material with both gains doubled too)")
    lines.append("chosen: " + choice)
    return "\n".join(lines), choice


def slave_name(loop: str) -> str:
    return loop


def verify_one(args: tuple[str, str]) -> str:
    from server.control.offline import Scenario, run_scenario

    coupling, material = args
    sc = Scenario(
        coupling=coupling,
        material=material,
        object_temp_c=OBJECT_C,
        contact_at_s=CONTACT_S,
        release_at_s=RELEASE_S,
        duration_s=END_S,
    )
    s = run_scenario(sc, plant_config=_station_config()).summary()
    return (
        f"{coupling:24} {material:17} stable={s['stable']!s:5} events={s['safety_events']}"
        f" rms_T={s['rms_temperature_error_c']:.3f} C rms_phi={s['rms_flux_error_w']:.3f} W"
        f" display {s['display_temp_min_c']:.2f}..{s['display_temp_max_c']:.2f} C"
        f" {s.get('divergence') or ''}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--verify", action="store_true", help="check the shipped defaults")
    parser.add_argument("--coupling", choices=COUPLINGS, action="append")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--station", help="sweep the rig of this station profile")
    parser.add_argument("--json-out", help="write the chosen gains, {coupling: {loop: gains}}")
    args = parser.parse_args()
    if args.station:
        import os

        os.environ[STATION_ENV] = args.station
        _station_config()  # a bad file stops here, with its name
    couplings = args.coupling or list(COUPLINGS)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        if args.verify:
            jobs = [(c, m) for c in couplings for m in MATERIAL_NAMES]
            bad = 0
            for line in pool.map(verify_one, jobs):
                print(line, flush=True)
                bad += "stable=False" in line or "events=0" not in line
            print(f"{len(jobs) - bad}/{len(jobs)} runs stable without a safety event")
            return 0 if bad == 0 else 1
        choices = []
        for table, choice in pool.map(sweep, couplings):
            print(table, flush=True)
            print()
            choices.append(choice)
    print("\n".join(["chosen defaults:", *choices]))
    if args.json_out:
        import json
        import re

        chosen: dict[str, dict[str, dict[str, float]]] = {}
        for line in choices:
            coupling, _, rest = line.partition(": ")
            for loop, kp, ki in re.findall(r"(\w+)=PIDGains\(kp=([\d.e-]+), ki=([\d.e-]+)\)", rest):
                chosen.setdefault(coupling, {})[loop] = {"kp": float(kp), "ki": float(ki)}
        with open(args.json_out, "w") as fh:
            json.dump(chosen, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
