"""The physical limit of rendering a material on the simulated display (issue 15 item 1).

    .venv/bin/python tools/physical_limit.py [--object-temp 22] [--jobs 2] [--json out.json]

For each catalogue material: the best the display can do for the finger, knowing everything
(the object, the instant of contact, the finger's state), within the module's current and voltage
and the configured safety limits. It is a trajectory optimisation over the display's drive current
(scipy SLSQP), objective: the finger's contact-induced heat flux through the display over the first
2 s of contact matches a bare finger's touching the object, in the least-squares sense.

The models are the simulator's own (drivers/sim, nothing re-derived):
- the display: the master half of `drivers.sim.assembly._build` - skin cells over the perfused
  37 C core (conduction.py), the finger's contact resistance, the flux sensor's copper layer and
  thermopile, the Table I Peltier between its face and sink plates, the heat sink to ambient -
  with the Peltier heats of peltier.py eqs. (1)-(2) (alpha I T from the start of each 10 ms step,
  as plant.py does);
- the bare finger: the same skin grid touching the object's cells (30 mm, insulated back) through
  the *same* finger contact resistance (3e-3 m^2 K/W: Ho & Jones 2006 via REFERENCES.md section 1,
  which reproduces the ~5 C measured on copper). The display cannot take away the resistance of
  the finger's own skin contact, and a real finger on a real block has it, so this is the
  reference every rendering is judged against. The semi-infinite two-body solution without it
  (Carslaw & Jaeger 1959 section 2.15), which the comparison used to quote, is printed beside it.

Both start at contact from the plant's initial state (finger surface `--finger-temp`, display 32 C,
sink at ambient); "contact-induced" means the flux minus its value at the instant of contact
(the steady flux a 34 C finger gives a 32 C display, or the air, is the same for every material).

Constraints (the configured ones, server.control.limits.SafetyLimits defaults):
|I| <= max_current_a,
|V| <= max_voltage_v (V = alpha (Th - Tc) + I R, eq. 3), the sensed display temperature within
display_min_c + guard_c .. display_max_c - guard_c (past the guard the supervisor pushes back),
and its rate of change over every 50 ms within the cooling and heating rate limits. The current is
piecewise constant over 50 ms (the display's fastest time constant, the sensor layer behind
the finger's contact resistance, is ~0.2 s).

Which constraint binds: the solve is repeated with each family relaxed (current and voltage x10,
no rate limit, the temperature window widened to 0-60 C); the family whose relaxation brings Q2
nearest the reference binds, if it moves the Q2 ratio by more than 0.05; otherwise the display's
own thermal mass is what limits, and "thermal mass" is named: the face plate (0.6 J/K) and the
sensor layer must move several kelvin at once, and the module's net cooling of its face,
alpha I Tc - I^2 R/2, peaks at ~5 W at I = alpha Tc/R ~ 3.7 A (eq. 1), so more current does not
help (above 3.7 A the Joule heat wins).

Imports numpy, scipy, drivers.sim and server.control.limits (no server runtime).
"""

from __future__ import annotations

import argparse
import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize

from drivers.sim.assembly import INPUTS, PlantConfig, _build
from drivers.sim.conduction import add_body, add_skin, skin_steady_profile, widths_for
from drivers.sim.materials import MATERIALS, Material
from drivers.sim.network import ThermalNetwork, discretize
from drivers.sim.peltier import KELVIN
from server.control.limits import SafetyLimits

WINDOW_S = 2.0  # Q2: the first 2 s of contact (Bergmann Tiest & Kappers 2009: the early cue)
DT_S = 0.01  # integration step (exact for the linear part: zero-order hold)
SEG_S = 0.05  # the current is piecewise constant over this
CATALOGUE = tuple(m for m in MATERIALS if m != "skin")


@dataclass(frozen=True)
class Bounds:
    """The constraint families of the solve (see the module docstring)."""

    current_a: float
    voltage_v: float
    temp_lo_c: float
    temp_hi_c: float
    cool_rate_c_per_s: float
    heat_rate_c_per_s: float

    @classmethod
    def from_limits(cls, lim: SafetyLimits) -> Bounds:
        return cls(
            lim.max_current_a,
            lim.max_voltage_v,
            lim.display_min_c + lim.guard_c,
            lim.display_max_c - lim.guard_c,
            lim.max_cool_rate_c_per_s,
            lim.max_heat_rate_c_per_s,
        )

    def relaxed(self, family: str) -> Bounds:
        if family == "current/voltage":
            return replace(self, current_a=10 * self.current_a, voltage_v=10 * self.voltage_v)
        if family == "rate limit":
            return replace(self, cool_rate_c_per_s=1e6, heat_rate_c_per_s=1e6)
        if family == "temperature limit":
            return replace(self, temp_lo_c=0.0, temp_hi_c=60.0)
        raise ValueError(family)


class Display:
    """The master half of the plant, discretised at DT_S; state x (n,), vectorised over columns."""

    def __init__(self, cfg: PlantConfig) -> None:
        net, lay = _build(cfg, MATERIALS["cork"], False)
        a, b = net.matrices(INPUTS)
        assert lay.skin is not None
        idx = [*lay.skin.nodes, lay.sensor_m, lay.face_m, lay.hot_m, lay.sink_m]
        rest = [i for i in range(lay.n) if i not in idx]
        if np.any(a[np.ix_(idx, rest)]):
            raise RuntimeError("the master is not separable from the slave in the network")
        am = a[np.ix_(idx, idx)]
        bm = b[np.ix_(idx, [0, 1, 2, 3])]  # core, ambient, p_face_m, p_sink_m
        self.phi, self.gamma = discretize(am, bm, DT_S)
        pos = {node: k for k, node in enumerate(idx)}
        self.i_sensor, self.i_face = pos[lay.sensor_m], pos[lay.face_m]
        self.i_hot, self.i_skin0 = pos[lay.hot_m], pos[lay.skin.surface_node]
        self.n = len(idx)
        mod = cfg.module
        self.alpha, self.r_ohm = mod.seebeck_v_per_k, mod.resistance_ohm
        self.core_c, self.ambient_c = cfg.skin.core_temp_c, cfg.ambient_c
        # Finger flux: across the contact resistance, surface cell -> sensor layer.
        self.g_finger = lay.g_finger_w_per_k
        x0 = np.empty(self.n)
        x0[: len(lay.skin.nodes)] = skin_steady_profile(lay.skin, cfg.skin, cfg.finger_temp_c)
        x0[[self.i_sensor, self.i_face]] = cfg.display_temp_c
        x0[[self.i_hot, pos[lay.sink_m]]] = cfg.ambient_c
        self.x0 = x0

    def run(self, currents: np.ndarray, sub: int) -> dict[str, np.ndarray]:
        """Currents (segments, cols) held `sub` steps each -> per step: finger flux (steps, cols),
        sensed display temperature and voltage at each step's start."""
        segs, cols = currents.shape
        steps = segs * sub
        x = np.repeat(self.x0[:, None], cols, axis=1)
        flux = np.empty((steps + 1, cols))
        temp = np.empty((steps + 1, cols))
        volt = np.empty((steps, cols))
        u = np.empty((4, cols))
        u[0], u[1] = self.core_c, self.ambient_c
        gph, gga = self.phi, self.gamma
        al, hr = self.alpha, 0.5 * self.r_ohm
        k = 0
        for s in range(segs):
            i = currents[s]
            joule = hr * i * i
            for _ in range(sub):
                flux[k] = self.g_finger * (x[self.i_skin0] - x[self.i_sensor])
                temp[k] = x[self.i_sensor]
                tf, th = x[self.i_face], x[self.i_hot]
                volt[k] = al * (th - tf) + 2.0 * hr * i
                u[2] = joule - al * i * (tf + KELVIN)
                u[3] = joule + al * i * (th + KELVIN)
                x = gph @ x + gga @ u
                k += 1
        flux[k] = self.g_finger * (x[self.i_skin0] - x[self.i_sensor])
        temp[k] = x[self.i_sensor]
        return {"flux": flux, "temp": temp, "volt": volt}


def bare_finger_flux(
    cfg: PlantConfig, material: Material, object_temp_c: float, steps: int
) -> np.ndarray:
    """Contact-induced flux [W] from the modelled finger into the object, at each step's start."""
    net = ThermalNetwork()
    skin = add_skin(net, cfg.area_m2, cfg.skin, "core")
    obj = add_body(net, "obj", material, widths_for(material, cfg.object_depth_m), cfg.area_m2)
    g = 1.0 / (
        cfg.finger_contact_resistance_m2k_per_w / cfg.area_m2
        + skin.surface_resistance_k_per_w
        + obj.surface_resistance_k_per_w
    )
    net.link(skin.surface_node, obj.surface_node, g)
    a, b = net.matrices(["core"])
    phi, gamma = discretize(a, b, DT_S)
    x = np.empty(net.size)
    x[list(skin.nodes)] = skin_steady_profile(skin, cfg.skin, cfg.finger_temp_c)
    x[list(obj.nodes)] = object_temp_c
    s0, o0 = skin.surface_node, obj.surface_node
    # Before contact the surface is held at the finger temperature: that steady outflow is the
    # baseline (what the air takes), removed so that only the contact-induced flux remains.
    before = skin.surface_conductance_w_per_k * (x[s0] - cfg.finger_temp_c)
    out = np.empty(steps + 1)
    u = np.array([cfg.skin.core_temp_c])
    for k in range(steps + 1):
        out[k] = g * (x[s0] - x[o0])
        x = phi @ x + gamma @ u
    return out - before


def ideal_q2_j(cfg: PlantConfig, material: Material, object_temp_c: float) -> float:
    """Semi-infinite two-body Q2, no contact resistance: 2 A e_eff dT sqrt(t/pi) (C&J 1959)."""
    e_skin, e_obj = cfg.skin.material.effusivity, material.effusivity
    e_eff = e_skin * e_obj / (e_skin + e_obj)
    dt = cfg.finger_temp_c - object_temp_c
    return 2.0 * cfg.area_m2 * e_eff * dt * math.sqrt(WINDOW_S / math.pi)


def _q2(flux: np.ndarray, baseline: np.ndarray | float = 0.0) -> np.ndarray:
    """Heat over the window above `baseline` [W]: trapezoid, J."""
    d = flux - baseline
    return DT_S * (0.5 * d[0] + d[1:-1].sum(axis=0) + 0.5 * d[-1])


def solve(
    display: Display, target: np.ndarray, bounds: Bounds, i0: np.ndarray | None = None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The current trajectory (segments,) that best matches `target` within `bounds`."""
    sub = round(SEG_S / DT_S)
    segs = round(WINDOW_S / SEG_S)
    h = 1e-4
    cache: dict[bytes, tuple[dict[str, np.ndarray], dict[str, np.ndarray]]] = {}
    scale = float(np.max(np.abs(target)) or 1.0)

    def evaluate(i: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        key = i.tobytes()
        hit = cache.get(key)
        if hit is None:
            cols = np.repeat(i[:, None], segs + 1, axis=1)
            cols[np.arange(segs), np.arange(segs) + 1] += h
            res = display.run(cols, sub)
            f = _features(res, target, bounds, sub, scale)
            base = {name: v[..., 0] for name, v in f.items()}
            jac = {name: (v[..., 1:] - v[..., :1]) / h for name, v in f.items()}
            hit = (base, jac)
            cache.clear()
            cache[key] = hit
        return hit

    x0 = np.zeros(segs) if i0 is None else i0
    lim = bounds.current_a
    result = minimize(
        lambda i: float(evaluate(i)[0]["cost"]),
        x0,
        jac=lambda i: evaluate(i)[1]["cost"],
        method="SLSQP",
        bounds=[(-lim, lim)] * segs,
        constraints=[
            {
                "type": "ineq",
                "fun": lambda i: evaluate(i)[0]["ineq"],
                "jac": lambda i: evaluate(i)[1]["ineq"],
            }
        ],
        options={"maxiter": 300, "ftol": 1e-10},
    )
    best = np.clip(result.x, -lim, lim)
    return best, display.run(best[:, None], sub)


def _features(
    res: dict[str, np.ndarray], target: np.ndarray, b: Bounds, sub: int, scale: float
) -> dict[str, np.ndarray]:
    """cost (cols,) and the inequality constraints >= 0 (m, cols), all O(1)."""
    err = (res["flux"] - res["flux"][:1]) - target[:, None]
    cost = np.mean(err * err, axis=0) / scale**2
    temp = res["temp"][::sub]  # segment ends
    rate = np.diff(temp, axis=0) / (sub * DT_S)
    volt = res["volt"]
    ineq = np.concatenate(
        [
            (temp[1:] - b.temp_lo_c) / 10.0,
            (b.temp_hi_c - temp[1:]) / 10.0,
            (rate + b.cool_rate_c_per_s) / 10.0,
            (b.heat_rate_c_per_s - rate) / 10.0,
            (b.voltage_v - volt[::sub]) / b.voltage_v,
            (b.voltage_v + volt[::sub]) / b.voltage_v,
            (b.voltage_v - volt[sub - 1 :: sub]) / b.voltage_v,
            (b.voltage_v + volt[sub - 1 :: sub]) / b.voltage_v,
        ]
    )
    return {"cost": cost, "ineq": ineq}


def limit_for(args: tuple[str, float, float]) -> dict[str, Any]:
    """The limit row entry for one material at one object temperature."""
    name, object_temp_c, finger_temp_c = args
    cfg = PlantConfig(finger_temp_c=finger_temp_c)
    mat = MATERIALS[name]
    display = Display(cfg)
    steps = round(WINDOW_S / DT_S)
    target = bare_finger_flux(cfg, mat, object_temp_c, steps)
    q_bare = float(_q2(target[:, None])[0])  # already contact-induced
    bounds = Bounds.from_limits(SafetyLimits())
    best, run = solve(display, target, bounds)
    q = float(_q2(run["flux"], run["flux"][0])[0])
    relaxed: dict[str, float] = {}
    ratio = q / q_bare
    for family in ("current/voltage", "rate limit", "temperature limit"):
        if abs(1.0 - ratio) < 0.02:  # matched: nothing binds
            relaxed[family] = ratio
            continue
        _, r = solve(display, target, bounds.relaxed(family), best)
        relaxed[family] = float(_q2(r["flux"], r["flux"][0])[0]) / q_bare
    gains = {f: abs(1.0 - ratio) - abs(1.0 - r) for f, r in relaxed.items()}
    top = max(gains, key=lambda f: gains[f])
    binding = top if gains[top] > 0.05 else "thermal mass"
    if abs(1.0 - ratio) < 0.02:
        binding = "none (matched)"
    temp = run["temp"][:, 0]
    return {
        "material": name,
        "object_temp_c": object_temp_c,
        "finger_temp_c": finger_temp_c,
        "q2_bare_j": q_bare,
        "q2_ideal_j": ideal_q2_j(cfg, mat, object_temp_c),
        "q2_limit_j": q,
        "ratio": ratio,
        "relaxed_ratio": relaxed,
        "binding": binding,
        "display_min_c": float(temp.min()),
        "display_max_c": float(temp.max()),
        "peak_current_a": float(np.max(np.abs(best))),
        "peak_voltage_v": float(np.max(np.abs(run["volt"]))),
    }


def compute(
    materials: tuple[str, ...] = CATALOGUE,
    object_temps_c: tuple[float, ...] = (22.0,),
    finger_temp_c: float = 34.0,
    jobs: int = 2,
) -> list[dict[str, Any]]:
    work = [(m, t, finger_temp_c) for t in object_temps_c for m in materials]
    if jobs <= 1:
        return [limit_for(w) for w in work]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(limit_for, work))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--object-temp", type=float, action="append")
    parser.add_argument("--finger-temp", type=float, default=34.0)
    parser.add_argument("--material", action="append", choices=CATALOGUE)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args()
    rows = compute(
        tuple(args.material or CATALOGUE),
        tuple(args.object_temp or (22.0,)),
        args.finger_temp,
        args.jobs,
    )
    print(
        f"{'material':18} {'T_obj':>5} {'Q2 ideal':>8} {'Q2 bare':>8} {'Q2 limit':>8} "
        f"{'ratio':>6}  binding (ratio with it relaxed)"
    )
    for r in rows:
        rel = ", ".join(f"{k} {v:.2f}" for k, v in r["relaxed_ratio"].items())
        print(
            f"{r['material']:18} {r['object_temp_c']:5.0f} {r['q2_ideal_j']:8.3f} "
            f"{r['q2_bare_j']:8.3f} {r['q2_limit_j']:8.3f} {r['ratio']:6.2f}  "
            f"{r['binding']} ({rel}); display {r['display_min_c']:.1f}..{r['display_max_c']:.1f}"
            f" C, |I| {r['peak_current_a']:.2f} A, |V| {r['peak_voltage_v']:.2f} V"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
