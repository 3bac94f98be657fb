"""The gain sweep: each coupling's contact pair chosen by transparency on a rig's model.

The sweep that chose the shipped `DEFAULT_GAINS` (bench/gain_sweep.py prints its tables) and
`teletherm autotune --method sweep`'s design (the same sweep on a station's identified model).

1. For a coupling, a grid of the two local controllers its law uses in contact (master loop x
   slave loop; factor-2 spacing in kp, ki = kp x a fixed ratio): temperature loops kp
   0.125-2 A/K with ki/kp = 1 /s, flux loops kp 0.0125-0.2 A/W with ki/kp = 5 /s; the other
   loops (the neutral regulation) keep `base`. Every grid point is run against every catalogue
   material (objects at 22 C, finger 34 C, ambient 25 C: contact at 1 s, release at 9 s, end at
   11 s, 1 kHz) on the batched plant (drivers/sim/batch.py: Plant's physics, all scenarios in one
   numpy step) with a vectorised copy of the four-channel law (the difference equations of
   server/control/pid.py and fourchannel.py, the bumpless hand-over included) and the
   thermocouple's noise and resolution on the inputs. No supervisor: the law alone must be
   stable (current limited to +-2.5 A like the controllers).
2. A point is *stable* when, for every material, server.control.metrics.transparency says
   `stable` (finite, no divergence in the contact window) and the display stays within 15-43 C.
   It is *chosen* among points whose gains doubled (both loops) are also stable for every
   material (an empirical gain margin of 2), by the lowest score = mean over materials of
   rms_temperature_error_c / 1 C + rms_flux_error_w / 1 W. Where no point has that margin, among
   the points stable for every material, the one with the most stable grid neighbours (each
   loop's gain halved or doubled alone), then the lowest score.

Deterministic (fixed seed, no wall clock in the results); one coupling is ~25-40 s of one core.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from drivers.sim.assembly import PlantConfig
from drivers.sim.batch import BatchPlant
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import OUTPUTS
from server.control.limits import NEUTRAL_MAX_C, NEUTRAL_MIN_C
from server.control.metrics import transparency
from server.control.pid import PIDGains
from server.control.schemes import CHANNELS, DEFAULT_GAINS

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
    """The master's and the slave's loop the coupling's law uses in contact."""
    ch = CHANNELS[coupling]
    return ("master_temp" if ch.c2 else "master_flux", "slave_temp" if ch.c3 else "slave_flux")


@dataclass(frozen=True)
class SweepSpec:
    """What is swept: the objects and each kind of loop's kp grid (ki = kp x its ratio).

    Each grid is ascending with factor-2 spacing, so that a point's "gains doubled" is the
    grid's next point in both loops (the gain-margin rule)."""

    materials: tuple[str, ...] = MATERIAL_NAMES
    temp_kp: tuple[float, ...] = TEMP_KP  # A/K
    flux_kp: tuple[float, ...] = FLUX_KP  # A/W

    def __post_init__(self) -> None:
        unknown = [m for m in self.materials if m not in MATERIALS]
        if not self.materials or unknown:
            raise ValueError(f"sweep materials: unknown or none: {unknown}")
        for name, kps in (("temp_kp", self.temp_kp), ("flux_kp", self.flux_kp)):
            ok = bool(kps) and all(k > 0 and math.isfinite(k) for k in kps)
            ok = ok and all(math.isclose(b, 2 * a) for a, b in itertools.pairwise(kps))
            if not ok:
                raise ValueError(f"sweep {name} {kps}: positive, ascending by factors of 2")


def grid(kind: str, spec: SweepSpec | None = None) -> list[PIDGains]:
    spec = spec or SweepSpec()
    if kind.endswith("temp"):
        return [PIDGains(kp=k, ki=k * TEMP_KI_RATIO) for k in spec.temp_kp]
    return [PIDGains(kp=k, ki=k * FLUX_KI_RATIO) for k in spec.flux_kp]


def base_gains(coupling: str, base: Mapping[str, PIDGains] | None = None) -> dict[str, PIDGains]:
    """Every loop's gains outside the grid: `base` where given, else the shipped ones."""
    shipped = DEFAULT_GAINS[coupling]
    return {
        loop: (base or {}).get(loop, getattr(shipped, loop))
        for loop in ("master_temp", "master_flux", "slave_temp", "slave_flux")
    }


def simulate(
    coupling: str,
    points: list[Point],
    rig: PlantConfig | None = None,
    base: Mapping[str, PIDGains] | None = None,
    materials: tuple[str, ...] = MATERIAL_NAMES,
) -> list[dict[str, dict[str, float]]]:
    """Run every point x material on one BatchPlant; metrics per point and material."""
    ch = CHANNELS[coupling]
    m_loop, s_loop = loops_of(coupling)
    fixed = base_gains(coupling, base)
    scen = list(itertools.product(range(len(points)), materials))
    rig = rig or PlantConfig()
    cfgs = [rig.with_(material=MATERIALS[m], object_temp_c=OBJECT_C) for _, m in scen]
    plant = BatchPlant(cfgs, dt_s=DT)
    tc = cfgs[0].thermocouple
    fs = cfgs[0].flux_sensor
    debounce_k = math.ceil(cfgs[0].contact_switch.debounce_s * RATE_HZ - 1e-9)
    gains = {loop: [g] * len(scen) for loop, g in fixed.items()}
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


@dataclass
class SweepRow:
    master: PIDGains
    slave: PIDGains
    stable_count: int
    materials: int
    margin_ok: bool  # stable for every material, and with both gains doubled too
    score: float
    worst_rms_t_c: float
    first_failure: str
    stable_neighbours: int = 0  # grid neighbours (one loop halved or doubled) stable on all


@dataclass
class SweepResult:
    """One coupling's sweep: the grid's rows and the choice (None: no point stable on all)."""

    coupling: str
    master_loop: str
    slave_loop: str
    rows: list[SweepRow]
    chosen: Point | None
    score: float | None
    note: str = ""  # how the choice was made when no point has the gain margin
    elapsed_s: float = 0.0
    base: dict[str, PIDGains] = field(default_factory=dict)

    def chosen_gains(self) -> dict[str, PIDGains]:
        """The contact pair chosen ({} when none)."""
        return self.pair(self.chosen) if self.chosen is not None else {}

    def pair(self, point: Point) -> dict[str, PIDGains]:
        return {self.master_loop: point.master, self.slave_loop: point.slave}

    def ranked(self) -> list[Point]:
        """Every point stable on every object, best first by the choice's own rule: those with
        the gain margin by score, then the others by most stable neighbours, then score (the
        chosen one is first)."""
        ok = [r for r in self.rows if r.stable_count == r.materials]
        ok.sort(
            key=lambda r: (not r.margin_ok, 0 if r.margin_ok else -r.stable_neighbours, r.score)
        )
        return [Point(r.master, r.slave) for r in ok]


def sweep(
    coupling: str,
    rig: PlantConfig | None = None,
    base: Mapping[str, PIDGains] | None = None,
    spec: SweepSpec | None = None,
) -> SweepResult:
    """Sweep one coupling on `rig` (default: the nominal plant), the other loops at `base`."""
    t0 = time.perf_counter()
    spec = spec or SweepSpec()
    m_loop, s_loop = loops_of(coupling)
    gm, gs = grid(m_loop, spec), grid(s_loop, spec)
    points = [Point(a, b) for a in gm for b in gs]
    res = simulate(coupling, points, rig, base, spec.materials)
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
    rows: list[SweepRow] = []
    for (a, b), k in index.items():
        r = res[k]
        margin = index.get((a + 1, b + 1))
        ok_margin = stable_all[k] and margin is not None and stable_all[margin]
        around = ((a - 1, b), (a + 1, b), (a, b - 1), (a, b + 1))
        n_nb = sum(stable_all[index[p]] for p in around if p in index)
        rows.append(
            SweepRow(
                master=gm[a],
                slave=gs[b],
                stable_count=sum(int(v["stable"]) for v in r.values()),
                materials=len(r),
                margin_ok=ok_margin,
                score=scores[k],
                worst_rms_t_c=max(v["rms_t"] for v in r.values()),
                first_failure=next(
                    (f"{m}: {v['why']}" for m, v in r.items() if not v["stable"]), ""
                ),
                stable_neighbours=n_nb,
            )
        )
    result = SweepResult(
        coupling=coupling,
        master_loop=m_loop,
        slave_loop=s_loop,
        rows=rows,
        chosen=None,
        score=None,
        elapsed_s=time.perf_counter() - t0,
        base=base_gains(coupling, base),
    )
    ranked = result.ranked()  # the choice's rule, in one place
    if ranked:
        result.chosen = ranked[0]
        row = next(r for r in rows if (r.master, r.slave) == (ranked[0].master, ranked[0].slave))
        result.score = row.score
        if not row.margin_ok:
            result.note = f"no gain margin of 2; {row.stable_neighbours} stable neighbours"
    return result


def format_sweep(result: SweepResult) -> tuple[str, str]:
    """The printed table and the chosen-gains line (bench/gain_sweep.py's output)."""
    r0 = result.rows[0]
    lines = [
        f"== {result.coupling}: {result.master_loop} x {result.slave_loop} "
        f"({len(result.rows)} points x {r0.materials} materials, {result.elapsed_s:.0f} s)",
        f"{result.master_loop + ' kp':>16} {result.slave_loop + ' kp':>16}"
        "  stable  score  worst rms_T  first failure",
    ]
    for row in result.rows:
        mark = "*" if row.margin_ok else " "
        lines.append(
            f"{row.master.kp:>16g} {row.slave.kp:>16g}  {row.stable_count:>2}/{row.materials}"
            f"{mark} {row.score:6.3f}  {row.worst_rms_t_c:8.3f}     {row.first_failure[:60]}"
        )
    if result.chosen is None:
        choice = f"{result.coupling}: no grid point is stable for every material"
    else:
        a, b = result.chosen.master, result.chosen.slave
        note = f" ({result.note})" if result.note else ""
        choice = (
            f"{result.coupling}: {result.master_loop}=PIDGains(kp={a.kp:g}, ki={a.ki:g}), "
            f"{result.slave_loop}=PIDGains(kp={b.kp:g}, ki={b.ki:g})  "
            f"score {result.score:.3f}{note}"
        )
    lines.append("(* = stable for every material with both gains doubled too)")
    lines.append("chosen: " + choice)
    return "\n".join(lines), choice
