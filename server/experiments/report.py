"""A session's report, from its stored trials: what the console shows and the API returns.

`session_report(factory, session_id)` reads the trials and answers and applies `analysis` as
the protocol's kind asks: percent correct per condition and per coupling for every kind with a
right answer, d' (2AFC/m-AFC from Pc; same-different by the yes/no approximation with
"different" as signal), the confusion matrix for identification, a psychometric fit for
constant stimuli, thresholds and tracks for staircases/QUEST (from the running protocol's own
summary while the session runs — `live_summary` — else from the summary stored at its end),
QST thresholds for method of limits, and mean transparency metrics per coupling.

Every rate that enters a d' is corrected by the log-linear rule (Hautus 1995, Behav. Res.
Methods Instrum. Comput. 27, 46-51: add 0.5 to the count and 1 to the number of trials, every
cell alike), so that a condition or level answered 1/1 or 0/1 gets a finite, non-zero d' (the
1/(2N) rule turns 1/1 into 0.5, i.e. d' = 0, exactly wrong).

`trial_transparency(factory, trial_id)` computes one trial's metrics from its recorded samples
(`server.control.metrics.transparency`); the runner stores them on the trial when it completes.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.control.metrics import transparency
from server.experiments import analysis as A
from server.experiments.definitions import load_definition
from server.storage.export import load_trial_samples
from server.storage.models import Event, ExperimentSession, Protocol, Response, Trial

METRIC_KEYS = (
    "rms_temperature_error_c",
    "max_temperature_error_c",
    "rms_flux_error_w",
    "max_flux_error_w",
)


def _safe(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): _safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _safe(value.tolist())
    return value


def trial_transparency(factory: sessionmaker[Session], trial_id: int) -> dict[str, Any]:
    """Transparency metrics of one trial's samples ({} when it has none)."""
    cols = load_trial_samples(factory, trial_id)
    needed = ("t_s", "T_display_c", "T_robot_c", "phi_master_w", "phi_slave_w", "contact")
    if not cols or any(c not in cols for c in needed) or cols["t_s"].size < 2:
        return {}
    result = transparency(*(cols[c] if c != "contact" else cols[c] > 0.5 for c in needed))
    return dict(_safe(result))


def trial_rows(factory: sessionmaker[Session], session_id: int) -> list[dict[str, Any]]:
    with factory() as db:
        query = (
            select(Trial, Response)
            .outerjoin(Response, Response.trial_id == Trial.id)
            .where(Trial.session_id == session_id)
            .order_by(Trial.index)
        )
        rows = []
        for t, r in db.execute(query):
            rows.append(
                {
                    "trial_id": t.id,
                    "index": t.index,
                    "block": (t.stimulus or {}).get("block"),
                    "practice": t.practice,
                    "condition": t.condition,
                    "coupling": t.coupling,
                    "staircase": t.staircase,
                    "intensity": t.intensity,
                    "state": t.state,
                    "outcome": t.outcome,
                    "correct_answer": t.correct_answer,
                    "answer": None if r is None else r.answer,
                    "value": None if r is None else r.value,
                    "correct": None if r is None else r.correct,
                    "reaction_time_s": None if r is None else r.reaction_time_s,
                    "confidence": None if r is None else r.confidence,
                    "metrics": t.metrics or {},
                }
            )
        return rows


#: The correction of every rate in a d' (module docstring; analysis._rate).
DPRIME_CORRECTION = "loglinear"


def session_report(
    factory: sessionmaker[Session],
    session_id: int,
    live_summary: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The report; `live_summary` is the running protocol's `summary()` (while it runs)."""
    with factory() as db:
        session = db.get(ExperimentSession, session_id)
        if session is None:
            raise LookupError(f"no session {session_id}")
        protocol = db.get_one(Protocol, session.protocol_id)
        definition = load_definition(protocol.definition)
        summary_event = db.scalars(
            select(Event)
            .where(Event.session_id == session_id, Event.name == "summary")
            .order_by(Event.id.desc())
        ).first()
        summary = None if summary_event is None else summary_event.data
        state = session.state
    rows = trial_rows(factory, session_id)
    scored = [r for r in rows if not r["practice"] and r["state"] == "complete"]
    report: dict[str, Any] = {
        "session_id": session_id,
        "state": state,
        "kind": definition.kind,
        "n_trials": len(rows),
        "n_scored": len(scored),
        "percent_correct": A.percent_correct(scored),
        "percent_correct_by_coupling": A.percent_correct(scored, by="coupling"),
        # trials whose stimulus the supervisor clipped (server.control.limiting): not rendered
        # as the protocol asked; the experimenter decides whether they count
        "limited_trials": [
            {
                "trial_id": r["trial_id"],
                "index": r["index"],
                "limited_events": r["metrics"]["limited_events"],
                "limited_s": r["metrics"].get("limited_s"),
            }
            for r in rows
            if r["metrics"].get("limited_events")
        ],
    }
    answered = [r for r in scored if r["correct"] is not None]
    kind = definition.kind
    forced_choice = kind == "nafc" or getattr(definition, "reference", None) is not None
    if forced_choice and answered:  # yes/no levels have no false-alarm rate: no d'
        n_alt = 2  # levels, staircases and QUEST are 2AFC against the reference (or yes/no)
        if kind == "nafc":
            n_alt = len(definition.conditions[0].foils) + 1  # type: ignore[union-attr]
        dprimes = {}
        for cond, pc in report["percent_correct"].items():
            if n_alt == 2:
                dprimes[cond] = A.dprime_2afc(pc["n_correct"], pc["n"], DPRIME_CORRECTION)
            else:
                rate = A._rate(pc["n_correct"], pc["n"], DPRIME_CORRECTION)
                dprimes[cond] = A.dprime_nafc(rate, n_alt)
        report["dprime"] = dprimes
    if kind == "same_different" and answered:
        sig = [r for r in answered if r["correct_answer"] == "different"]
        noise = [r for r in answered if r["correct_answer"] == "same"]
        if sig and noise:
            hits = sum(r["answer"] == "different" for r in sig)
            fas = sum(r["answer"] == "different" for r in noise)
            report["dprime"] = {
                "all": A.dprime_yes_no(hits, len(sig), fas, len(noise), DPRIME_CORRECTION)
            }
    if kind == "identification":
        labels = (
            [c.value for c in definition.prompt.choices]
            if definition.prompt.choices
            else (
                list(dict.fromkeys(i.answer for i in definition.items))  # type: ignore[union-attr]
            )
        )
        with_answer = [r for r in scored if r["answer"] is not None]
        names, matrix = A.confusion_matrix(
            [str(r["correct_answer"]) for r in with_answer],
            [str(r["answer"]) for r in with_answer],
            labels,
        )
        report["confusion"] = {"labels": names, "matrix": matrix.tolist()}
    if kind == "constant_stimuli" and answered:
        by_level: dict[float, list[int]] = defaultdict(lambda: [0, 0])
        for r in answered:
            by_level[float(r["intensity"])][0] += 1 if r["correct"] else 0
            by_level[float(r["intensity"])][1] += 1
        levels = sorted(by_level)
        k = [by_level[x][0] for x in levels]
        n = [by_level[x][1] for x in levels]
        report["levels"] = {"x": levels, "k": k, "n": n}
        two_afc = definition.reference is not None  # type: ignore[union-attr]
        if len(levels) >= 3:
            try:
                fit = A.fit_psychometric(
                    levels,
                    k,
                    n,
                    family="logistic",
                    guess=0.5 if two_afc else None,
                    bootstrap=100,
                    seed=session_id,
                )
                report["psychometric_fit"] = fit.as_dict()
            except (ValueError, RuntimeError) as exc:
                report["psychometric_fit"] = {"error": str(exc)}
    if live_summary is not None:
        summary = live_summary
    if kind in ("staircase", "quest") and summary:
        report["adaptive"] = summary.get("blocks", [])
        report["adaptive_live"] = live_summary is not None
    if kind == "method_of_limits":
        report["qst"] = A.qst_thresholds(scored, definition.baseline_c)  # type: ignore[union-attr]
    by_coupling: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in scored:
        for key in METRIC_KEYS:
            v = r["metrics"].get(key)
            if isinstance(v, int | float) and math.isfinite(v):
                by_coupling[r["coupling"]][key].append(float(v))
    report["transparency_by_coupling"] = {
        c: {k: float(np.mean(v)) for k, v in m.items()} for c, m in by_coupling.items()
    }
    return dict(_safe(report))
