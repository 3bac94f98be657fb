"""`board-check`'s output: a readable report (one line per clause, with its figures) or JSON."""

from __future__ import annotations

import json
from typing import Any

from drivers.boardcheck.clauses import CLAUSES, Verdict
from drivers.boardcheck.run import BoardResult, CheckResult

MARK = {"pass": "PASS", "fail": "FAIL", "skip": "SKIP"}


def as_json(result: CheckResult) -> dict[str, Any]:
    return {
        "ok": result.passed,
        "boards": [board_json(b) for b in result.boards],
        "pair": result.pair.as_dict() if result.pair is not None else None,
    }


def board_json(b: BoardResult) -> dict[str, Any]:
    ident = b.identity
    return {
        "port": b.url,
        "ok": b.passed,
        "error": b.error or None,
        "board_id": ident.board_id if ident else None,
        "firmware": ident.firmware if ident else None,
        "sides": [ch.side.value for ch in ident.channels] if ident else None,
        "clauses": [v.as_dict() for v in b.verdicts.sorted()],
    }


def text(result: CheckResult) -> str:
    lines: list[str] = []
    for b in result.boards:
        ident = b.identity
        head = f"board-check {b.url}"
        if ident is not None:
            sides = ", ".join(ch.side.value for ch in ident.channels)
            head += (
                f": {ident.board_id} ({ident.firmware}), {len(ident.channels)} channel(s): {sides}"
            )
        lines.append(head)
        if b.error:
            lines.append(f"  ERROR {b.error}")
        lines += [line(v) for v in b.verdicts.sorted()]
    if result.pair is not None:
        lines.append("both boards")
        lines.append(line(result.pair))
    verdicts = [v for b in result.boards for v in b.verdicts.sorted()]
    if result.pair is not None:
        verdicts.append(result.pair)
    counts = {k: sum(v.status == k for v in verdicts) for k in MARK}
    failed = sorted({v.clause for v in verdicts if v.status == "fail"}, key=list(CLAUSES).index)
    outcome = "PASS" if result.passed else f"FAIL (clauses {', '.join(failed) or 'none'})"
    lines.append(f"board-check: {counts['pass']} pass, {counts['fail']} fail, "
                 f"{counts['skip']} skipped -> {outcome}")  # fmt: skip
    return "\n".join(lines)


def line(v: Verdict) -> str:
    out = f"  {MARK[v.status]} {v.clause:<4} {CLAUSES[v.clause]}"
    if v.detail:
        out += f"\n         {v.detail}"
    if v.figures:
        out += "\n         " + ", ".join(f"{k}={_fmt(x)}" for k, x in v.figures.items())
    return out


def _fmt(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}={_fmt(x)}" for k, x in value.items()) + "}"
    return json.dumps(value) if isinstance(value, str) else str(value)
