"""REST edge values: schemathesis with huge integers and non-ASCII strings, in process (ASGI).

test_rest_fuzz.py draws from the schema as it is, so an id beyond SQLite's 64-bit INTEGER
(`OverflowError: Python int too large to convert to SQLite INTEGER`, a 500) came up only by
chance. Here the schema is rewritten before drawing: every integer (path, query, body) becomes
one at or beyond 2**63 and every free string a non-ASCII one (any plane,
controls and surrogates excluded by JSON), so each operation is sent exactly the values that
broke it (issue 14 item 10). Any 5xx fails the test; a 422 must name its field (the same
check as test_rest_fuzz.py).

Against the real `teletherm serve` on the simulator (the same `fuzz_server` as
test_rest_fuzz.py; schemathesis' in-process ASGI transport deadlocked on the routes that await
the control loop), with a few examples per operation so the run stays short.
"""

from __future__ import annotations

import contextlib
import json
import urllib.request
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable

schemathesis = pytest.importorskip("schemathesis")
from tests.reliability.test_rest_fuzz import _validation_errors_name_fields  # noqa: E402

#: Examples per operation. Each one is a huge integer or a non-ASCII string in every field.
EXAMPLES = 6
HUGE = 2**63
#: Letters, digits, symbols and spaces from every plane (no controls, no surrogates), as a
#: custom string format (a regex over such ranges made hypothesis crawl).
UNICODE_FORMAT = "teletherm-unicode"
schemathesis.openapi.format(
    UNICODE_FORMAT,
    st.text(
        st.characters(min_codepoint=0xA0, exclude_categories=("Cc", "Cs", "Co", "Cn")),
        min_size=1,
        max_size=12,
    ),
)


def _huge(node: Any) -> Any:
    """The schema with every integer beyond 64 bits and every free string non-ASCII."""
    if isinstance(node, list):
        return [_huge(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {k: _huge(v) for k, v in node.items()}
    if out.get("type") == "integer":
        for key in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum", "multipleOf"):
            out.pop(key, None)
        out["minimum"] = HUGE
    elif out.get("type") == "string" and "enum" not in out and "format" not in out:
        for key in ("pattern", "minLength", "maxLength"):
            out.pop(key, None)
        out["format"] = UNICODE_FORMAT
    return out


def _schema(server: Any) -> Any:
    with urllib.request.urlopen(f"{server.base}/openapi.json", timeout=30) as r:
        raw = json.loads(r.read())
    for path_item in raw.get("paths", {}).values():
        for operation in path_item.values():
            if isinstance(operation, dict):
                for parameter in operation.get("parameters", []):
                    if parameter.get("name") == "token":  # a bad token is only a 401
                        parameter["schema"] = {"type": "string"}
    raw["components"] = _huge(raw.get("components", {}))
    raw["paths"] = _huge(raw["paths"])
    return schemathesis.openapi.from_dict(raw)


def _fuzz(operation: Any, server: Any, problems: list[str]) -> int:
    sent = 0

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        derandomize=True,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
        database=None,
    )
    @given(data=st.data())
    def run(data: st.DataObject) -> None:
        nonlocal sent
        case = data.draw(operation.as_strategy())
        response = case.call(base_url=server.base, headers=server.auth, timeout=15)
        sent += 1
        label = f"{operation.method.upper()} {operation.path}"
        if response.status_code >= 500:
            problems.append(
                f"{label}: {response.status_code} for path {case.path_parameters!r} "
                f"query {case.query!r} body {case.body!r}: {response.text[:300]}"
            )
            return
        problems.extend(
            _validation_errors_name_fields(response.status_code, response.content, label)
        )

    with contextlib.suppress(Unsatisfiable):
        run()
    return sent


def test_huge_integers_and_unicode_never_make_a_server_error(fuzz_server: Any) -> None:
    schema = _schema(fuzz_server)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert operations, "the OpenAPI schema lists no operation"
    problems: list[str] = []
    total = sum(_fuzz(op, fuzz_server, problems) for op in operations)
    assert total >= len(operations), total
    unique = sorted(set(problems))
    assert not unique, f"{len(unique)} problem(s) in {total} requests:\n" + "\n".join(unique[:40])


def test_the_rewrite_reaches_every_integer_and_string() -> None:
    """The rewritten schema can fail: a nested body id and a path id are both made huge."""
    schema = {
        "parameters": [{"name": "trial_id", "in": "path", "schema": {"type": "integer"}}],
        "body": {
            "properties": {
                "ids": {"type": "array", "items": {"type": "integer", "maximum": 10}},
                "name": {"type": "string", "maxLength": 64},
                "kind": {"type": "string", "enum": ["a", "b"]},
            }
        },
    }
    out = _huge(schema)
    assert out["parameters"][0]["schema"] == {"type": "integer", "minimum": HUGE}
    assert out["body"]["properties"]["ids"]["items"] == {"type": "integer", "minimum": HUGE}
    assert out["body"]["properties"]["name"] == {"type": "string", "format": UNICODE_FORMAT}
    assert "format" not in out["body"]["properties"]["kind"]
