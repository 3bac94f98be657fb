"""REST bad input: schemathesis against the real server's own OpenAPI schema (bounded).

For every operation in `/openapi.json`, hypothesis draws requests that fit the schema and
requests that do not (schemathesis' positive and negative modes) and sends them, with the
experimenter token, to the real `teletherm serve` process on the simulator. Every response must:

- never be a 5xx (`not_a_server_error`);
- match the schema's declared response body and content type;
- when it is a 422, name the offending field in every error (`loc` beyond the bare location),
  so the console can put the message next to the right input.

Bounded for `make test`: a few examples per operation and per mode. The e-stop and reset
operations run too (on the simulator that is harmless) — the station must survive the lot:
`/api/health` answers at the end and the loop is still ticking.
"""

from __future__ import annotations

import contextlib
import json
import time
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    response_schema_conformance,
)

#: Requests per run, spread over the operations (both modes): bounded whatever the API grows to.
TOTAL_EXAMPLES = 100

#: Problems found and reported to the owner, not fixed yet: (label prefix, problem prefix) ->
#: where. Only these make the test xfail; any other problem fails it. Remove an entry once fixed.
KNOWN_GAPS: dict[tuple[str, str], str] = {}
#: A body-level error may only say "body" when there is no field to name.
BODY_LEVEL_TYPES = {"json_invalid", "missing", "model_attributes_type", "dict_type", "model_type"}


def _validation_errors_name_fields(status: int, content: bytes, label: str) -> list[str]:
    if status != 422:
        return []
    try:
        detail = json.loads(content).get("detail")
    except (ValueError, AttributeError):
        return [f"{label}: a 422 that is not a JSON object: {content[:200]!r}"]
    if isinstance(detail, str):
        return [] if detail.strip() else [f"{label}: a 422 with an empty detail"]
    if isinstance(detail, dict):  # {"message": ..., "errors": [...]} (server/api/experiments)
        if not str(detail.get("message", "")).strip() and not detail.get("errors"):
            return [f"{label}: a 422 with neither message nor errors: {detail}"]
        detail = detail.get("errors") or []
        if not detail:
            return []
    problems = []
    for error in detail if isinstance(detail, list) else [{}]:
        if not isinstance(error, dict):
            problems.append(f"{label}: a validation error that is not an object: {error!r}")
            continue
        loc = error.get("loc") or []
        if not error.get("msg"):
            problems.append(f"{label}: a validation error without a message: {error}")
        if not loc:
            problems.append(f"{label}: a validation error without a location: {error}")
        elif len(loc) == 1 and error.get("type") not in BODY_LEVEL_TYPES:
            problems.append(f"{label}: the error names no field: {error}")
    return problems


def _summary(exc: BaseException) -> str:
    """One line per failed check: its title and the line saying what is wrong."""
    leaves = list(getattr(exc, "exceptions", None) or [exc])
    lines = []
    for leaf in leaves:
        text = [t.strip() for t in str(leaf).splitlines() if t.strip()]
        lines.append(" / ".join(text[:2])[:240])
    return " | ".join(sorted(set(lines)))


def _operations(server: Any) -> list[Any]:
    schema = schemathesis.openapi.from_url(f"{server.base}/openapi.json", wait_for_schema=30)
    ops = []
    for result in schema.get_all_operations():
        ops.append(result.ok())
    return ops


def _fuzz_operation(
    operation: Any, server: Any, mode: Any, problems: list[str], examples: int
) -> int:
    sent = 0

    @settings(
        max_examples=examples,
        deadline=None,
        derandomize=True,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
        database=None,
    )
    @given(data=st.data())
    def run(data: st.DataObject) -> None:
        nonlocal sent
        case = data.draw(operation.as_strategy(generation_mode=mode))
        response = case.call(base_url=server.base, headers=server.auth, timeout=15)
        sent += 1
        label = f"{operation.method.upper()} {operation.path} ({mode.value})"
        if response.status_code >= 500:
            problems.append(
                f"{label}: {response.status_code} for {case.body!r}: {response.text[:300]}"
            )
            return
        try:
            case.validate_response(
                response,
                checks=[not_a_server_error, response_schema_conformance, content_type_conformance],
            )
        except BaseExceptionGroup as exc:  # schemathesis' FailureGroup of check failures
            problems.append(f"{label}: {_summary(exc)}")
        except Exception as exc:
            problems.append(f"{label}: {_summary(exc)}")
        problems.extend(
            _validation_errors_name_fields(response.status_code, response.content, label)
        )

    # Unsatisfiable: e.g. negative data for an operation that takes no input at all.
    with contextlib.suppress(Unsatisfiable):
        run()
    return sent


def test_schemathesis_no_5xx_no_schema_violations_fields_named(fuzz_server) -> None:
    from schemathesis import GenerationMode

    problems: list[str] = []
    operations = _operations(fuzz_server)
    assert operations, "the OpenAPI schema lists no operation"
    total = 0
    per_mode = max(4, TOTAL_EXAMPLES // (2 * len(operations)))
    for operation in operations:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            total += _fuzz_operation(operation, fuzz_server, mode, problems, per_mode)
    assert total >= len(operations), total
    # The station survived the lot.
    health = fuzz_server.health()
    ticks0 = health["loop"]["ticks"]
    time.sleep(0.3)
    assert fuzz_server.health()["loop"]["ticks"] > ticks0, "the loop stopped ticking"
    unique = sorted(set(problems))

    def known(problem: str) -> bool:
        label, _, what = problem.partition(": ")
        return any(label.startswith(op) and what.startswith(kind) for op, kind in KNOWN_GAPS)

    real = [p for p in unique if not known(p)]
    assert not real, f"{len(real)} problem(s) in {total} requests:\n" + "\n".join(real[:30])
    if unique:
        pytest.xfail("known gaps (KNOWN_GAPS): " + "; ".join(unique))


@pytest.mark.parametrize(
    ("detail", "ok"),
    [
        ([{"loc": ["body", "kp"], "msg": "must be >= 0", "type": "greater_than_equal"}], True),
        ([{"loc": ["body"], "msg": "JSON decode error", "type": "json_invalid"}], True),
        ("display_max_c: 50 C is outside 5..48 C", True),
        ([{"loc": ["body"], "msg": "bad value", "type": "value_error"}], False),
        ([{"loc": [], "msg": "bad", "type": "value_error"}], False),
        ([{"loc": ["query", "rate"], "msg": "", "type": "float_parsing"}], False),
        ("", False),
    ],
)
def test_the_field_naming_check_itself(detail: Any, ok: bool) -> None:
    """The 422 check can fail: errors without a field or a message are caught."""
    body = json.dumps({"detail": detail}).encode()
    assert (_validation_errors_name_fields(422, body, "op") == []) is ok
