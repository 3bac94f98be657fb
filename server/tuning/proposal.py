"""Gains for every loop of every scheme, from a station's identified model: the JSON to apply.

Per loop (loops.py: each with its loads, in both drive directions), two methods:

- "margin" (design.py, the default): the PI for gain margin >= 2 and phase margin >= 45 deg on
  every load, designed on the heating and the cooling plant together (each direction's own design is
  reported beside it, `loops`: the heating plant, R I0 adding to alpha T, has the higher gain).
  A design from the model alone, for every loop; but the flux loops' local limit (~100 A/W) is
  three orders above what the bilateral loop tolerates: bench/gain_sweep.py finds the
  flux-master schemes drifting on metals (display still moving > 0.5 C/s after 8 s on copper)
  from 0.05 A/W - the scheme's limit (the flux-flux common mode has only the loads' physics to
  hold it), not the loop's - so under "margin" the flux loops are still "matched".
- "matched": each scheme's validated gains (schemes.DEFAULT_GAINS, chosen by the
  sweep on the nominal rig) rescaled to this rig: kp, ki times |P_nominal / P_station| at the
  reference loop's crossover on the nominal rig (geometric mean over loads and directions).
  That keeps each loop's gain at its crossover, hence its crossover frequency and margins, and
  the bilateral behaviour the sweep validated - closer to the sweep's Q2, but on a +-30 % rig
  flux-temperature still drifts on copper and aluminium, where "margin" is stable on every
  object (bench/autotune_check.py, docs/bringup.md part 2).
- "sweep" (sweep.py, verify.py): the contact pair of each scheme chosen as the shipped defaults
  were, by bench/gain_sweep.py's transparency sweep, but on the station's identified model: the
  grid point with the lowest temperature + flux tracking error over the 15 catalogue objects
  among those stable on every object with both gains doubled (an empirical gain margin of 2 on
  the nonlinear law, saturation included), the other loops (the neutral regulation) at the
  shipped gains the sweep runs with. The sweep's copy of the law has no supervisor, so its best
  `SWEEP_CANDIDATES` points are run in the real loop (the supervisor, `simulate`'s runner) on
  every object, best first, and the first that holds is proposed; none: the "margin" design.
  When the model is right this is the rig's own sweep (docs/bringup.md part 2: the same points,
  Q2 and settling on a +-30 % rig); ~10 min of 2 busy cores.
The margins of the gains proposed are stated on the station's plants either way.

Per scheme, the pair used in contact is then checked as a bilateral loop (coupled.py: stable at
twice the gains on every object, both directions) and scaled down if it is not. Each scheme's
entry has `apply`: the body of `PUT /api/control/coupling` (docs/api.md) that selects the scheme
with these gains, the margins stated per loop, and the predicted closed-loop step response of
each loop (design.step_response, at its worst load).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.sim.assembly import PlantConfig
from server.control.fourchannel import LOOPS
from server.control.pid import PIDGains
from server.control.schemes import CHANNELS, COUPLINGS, DEFAULT_GAINS
from server.tuning.coupled import coupled_scale, scheme_loops
from server.tuning.design import (
    Design,
    Responses,
    design_pi,
    margins,
    step_figures,
    step_response,
)
from server.tuning.loops import DIRECTION_A, LoopPlant, loop_plants
from server.tuning.sweep import Point, SweepResult, SweepSpec, sweep
from server.tuning.verify import run_args

FORMAT = "teletherm-gains-proposal/1"
METHODS = ("matched", "margin", "sweep")
STEP = {"temp": (1.0, "C", 10.0), "flux": (0.1, "W", 20.0)}


def _kind(loop: str) -> str:
    return "temp" if loop.endswith("temp") else "flux"


def _plants(cfg: PlantConfig, loop: str) -> list[LoopPlant]:
    return [p for d in DIRECTION_A for p in loop_plants(cfg, loop, d)]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _design_dict(d: Design) -> dict[str, Any]:
    return {k: (_finite(v) if isinstance(v, float) else v) for k, v in d.as_dict().items()}


def matched_gains(
    ref: PIDGains, nominal: list[LoopPlant], station: list[LoopPlant], rate_hz: float
) -> tuple[PIDGains, float]:
    """`ref` rescaled by |P_nominal / P_station| at its crossover on the nominal plants (at its
    PI corner ki/kp when it has none); returns the gains and the factor."""
    r_nom = Responses.of(nominal, rate_hz)
    _, _, fc, _, _ = margins(r_nom, ref.kp, ref.ki)
    w = 2 * math.pi * fc if math.isfinite(fc) and fc > 0 else (ref.ki / ref.kp if ref.kp else 1.0)
    wa = np.array([w])
    ratios = [
        abs(n.freq(wa)[0]) / abs(s.freq(wa)[0]) for n, s in zip(nominal, station, strict=True)
    ]
    factor = float(np.exp(np.mean(np.log(ratios))))
    return PIDGains(kp=ref.kp * factor, ki=ref.ki * factor, kd=ref.kd, tau_d_s=ref.tau_d_s), factor


#: Sweep points tried in the real loop, best first, before a scheme falls back to "margin".
SWEEP_CANDIDATES = 3


@dataclass
class SweepChoice:
    """A scheme's sweep and the first of its ranked points the real loop confirmed (None:
    none of the first SWEEP_CANDIDATES was stable on every object)."""

    result: SweepResult
    chosen: Point | None
    score: float | None
    tried: list[dict[str, Any]]


def _sweep_choices(cfg: PlantConfig, jobs: int, spec: SweepSpec | None) -> dict[str, SweepChoice]:
    """Each scheme swept on the station's model (its other loops at the shipped gains, as the
    sweep that chose them), then its best points checked in the real loop (verify.py)."""
    spec = spec or SweepSpec()
    schemes = [c for c in COUPLINGS if c != "none"]
    with contextlib.ExitStack() as stack:
        pmap: Any = map
        if jobs > 1:
            from concurrent.futures import ProcessPoolExecutor

            pmap = stack.enter_context(ProcessPoolExecutor(max_workers=jobs)).map
        n = len(schemes)
        results = list(pmap(sweep, schemes, [cfg] * n, [None] * n, [spec] * n))
        out: dict[str, SweepChoice] = {}
        for scheme, res in zip(schemes, results, strict=True):
            tried: list[dict[str, Any]] = []
            choice = SweepChoice(res, None, None, tried)
            scores = {(r.master, r.slave): r.score for r in res.rows}
            for point in res.ranked()[:SWEEP_CANDIDATES]:
                gains = {**res.base, **res.pair(point)}
                jobs_ = [(scheme, m, gains, cfg) for m in spec.materials]
                bad = [v for v in pmap(run_args, jobs_) if not v.ok]
                tried.append({
                    "gains": {k: g.as_dict() for k, g in res.pair(point).items()},
                    "score": scores[(point.master, point.slave)],
                    "real_loop_failures": [f"{v.material}: {v.why}" for v in bad],
                })  # fmt: skip
                if not bad:
                    choice.chosen, choice.score = point, scores[(point.master, point.slave)]
                    break
            out[scheme] = choice
    return out


def propose(
    cfg: PlantConfig,
    *,
    rate_hz: float = 1000.0,
    gain_margin: float = 2.0,
    phase_margin_deg: float = 45.0,
    nominal: PlantConfig | None = None,
    station: str | None = None,
    steps: bool = True,
    method: str = "margin",
    jobs: int = 1,
    sweep_spec: SweepSpec | None = None,
) -> dict[str, Any]:
    """The proposal for a station's model `cfg` (module docstring); `jobs` worker processes
    for the "sweep" method's simulations, `sweep_spec` its grid and objects (default: the
    sweep that chose the shipped gains)."""
    nominal = nominal or PlantConfig()
    plants = {loop: _plants(cfg, loop) for loop in LOOPS}
    if method not in METHODS:
        raise ValueError(f"method {method!r}: one of {', '.join(METHODS)}")
    base_method = "margin" if method == "sweep" else method
    nominal_plants = {
        loop: _plants(nominal, loop)
        for loop in LOOPS
        if _kind(loop) == "flux" or base_method == "matched"
    }
    loops: dict[str, Any] = {}
    designs: dict[str, Design] = {}
    responses = {loop: Responses.of(plants[loop], rate_hz) for loop in LOOPS}
    for loop in LOOPS:
        both = design_pi(responses[loop], rate_hz, gain_margin, phase_margin_deg)
        designs[loop] = both
        per_dir = {}
        for direction in DIRECTION_A:
            mine = responses[loop].subset([p.direction == direction for p in plants[loop]])
            per_dir[direction] = _design_dict(
                design_pi(mine, rate_hz, gain_margin, phase_margin_deg)
            )
        loops[loop] = {"local_limit": _design_dict(both), **per_dir}
    schemes: dict[str, Any] = {}
    initial: dict[str, tuple[dict[str, PIDGains], dict[str, str], dict[str, float]]] = {}
    for scheme in COUPLINGS:
        m_loop, s_loop = scheme_loops(CHANNELS[scheme])
        used = [m_loop, s_loop] + [
            x for x in ("master_temp", "slave_temp") if x not in (m_loop, s_loop)
        ]
        gains: dict[str, PIDGains] = {}
        how: dict[str, str] = {}
        note: dict[str, float] = {}
        for loop in used:
            if _kind(loop) == "temp" and base_method == "margin":
                d = designs[loop]
                gains[loop] = PIDGains(kp=d.kp, ki=d.ki)
                how[loop] = "margin"
            else:
                ref = getattr(DEFAULT_GAINS[scheme], loop)
                gains[loop], note[loop] = matched_gains(
                    ref, nominal_plants[loop], plants[loop], rate_hz
                )
                how[loop] = "matched"
        initial[scheme] = (gains, how, note)
    swept = _sweep_choices(cfg, jobs, sweep_spec) if method == "sweep" else {}
    for scheme in COUPLINGS:
        m_loop, s_loop = scheme_loops(CHANNELS[scheme])
        gains, how, note = initial[scheme]
        used = list(gains)
        sweep_info = None
        if scheme in swept:
            sc = swept[scheme]
            if sc.chosen is not None:  # the sweep's pair, the other loops as the sweep ran them
                for loop in used:
                    gains[loop] = sc.result.base[loop]
                    how[loop] = "shipped"
                for loop, g in sc.result.pair(sc.chosen).items():
                    gains[loop] = g
                    how[loop] = "sweep"
                note.clear()
            sweep_info = {
                "chosen": sc.chosen is not None,
                "score": sc.score,
                "note": (sc.result.note or None)
                if sc.chosen is not None
                else "no swept point held in the real loop: the margin design",
                "grid_stable_points": sum(r.stable_count == r.materials for r in sc.result.rows),
                "grid_points": len(sc.result.rows),
                "verified_materials": sc.result.rows[0].materials,
                "tried": sc.tried,
            }
        scale, bil_margin, worst = coupled_scale(
            cfg, CHANNELS[scheme], gains[m_loop], gains[s_loop], rate_hz, gain_margin
        )
        # The sweep's choice is validated on the nonlinear loop at twice its gains on every
        # object: the linear check is stated, not applied to it.
        applied = not (sweep_info and sweep_info["chosen"])
        if 0 < scale < 1 and applied:
            for loop in (m_loop, s_loop):
                g = gains[loop]
                gains[loop] = PIDGains(kp=g.kp * scale, ki=g.ki * scale)
        stated: dict[str, Any] = {}
        predicted: dict[str, Any] = {}
        for loop in used:
            g = gains[loop]
            resp = responses[loop]
            gm_, pm_, fc_, worst_load, _ = margins(resp, g.kp, g.ki)
            stated[loop] = {
                "gain_margin": _finite(gm_),
                "phase_margin_deg": _finite(pm_),
                "crossover_hz": _finite(fc_),
                "worst_load": worst_load,
            }
            if steps:
                step, unit, dur = STEP[_kind(loop)]
                plant = next(
                    (p for p in plants[loop] if f"{p.load}/{p.direction}" == worst_load),
                    plants[loop][0],
                )
                r = step_response(plant, g.kp, g.ki, step, dur)
                predicted[loop] = {
                    "step": step,
                    "unit": unit,
                    "load": f"{plant.load}/{plant.direction}",
                    **{k: _finite(v) for k, v in step_figures(r, step).items()},
                    **r,
                }
        body = {"coupling": scheme, "gains": {k: v.as_dict() for k, v in gains.items()}}
        schemes[scheme] = {
            "gains": body["gains"],
            "method": how,
            "matched_factor": note,
            "margins": stated,
            "bilateral": {
                "loops": [m_loop, s_loop],
                "scale": scale,
                "scale_applied": applied,
                "gain_margin": _finite(bil_margin),
                "worst": worst,
            },
            "predicted_step": predicted,
            **({"sweep": sweep_info} if sweep_info else {}),
            "apply": {"method": "PUT", "path": "/api/control/coupling", "body": body},
        }
    return {
        "format": FORMAT,
        "created": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "station": station,
        "rate_hz": rate_hz,
        "method": method,
        "targets": {"gain_margin": gain_margin, "phase_margin_deg": phase_margin_deg},
        "loops": loops,
        "schemes": schemes,
    }
