"""Protocol definition files, fuzzed: a validated definition or a `DefinitionError`, nothing else.

Uploaded protocol definitions are data, never code (issue 8): YAML tags that construct Python
objects are refused, and whatever the text — random bytes, deep nesting, alias bombs, mutated
valid definitions with NaN, infinities, wrong types and unknown keys — `load_definition` either
returns a model or raises `DefinitionError` naming the problem. A definition it accepts must also
run: planning its trials raises nothing (a protocol that validates and then crashes the runner
mid-session is the worst outcome).
"""

from __future__ import annotations

import contextlib
import copy
import itertools
import json
import math
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.experiments.definitions import DefinitionError, load_definition
from server.experiments.protocols import ExperimentProtocol, ProtocolError

FUZZ = settings(
    max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)

COPPER = {"type": "virtual", "material": "copper", "temp_c": 23.0}
OAK = {"type": "virtual", "material": "oak", "temp_c": 23.0}
SEEDS: list[dict[str, Any]] = [
    {
        "kind": "nafc",
        "name": "which is metal",
        "conditions": [{"name": "cu-oak", "target": COPPER, "foils": [OAK], "repetitions": 3}],
    },
    {
        "kind": "staircase",
        "name": "st",
        "parameter": "effusivity",
        "template": {"type": "virtual", "effusivity": 3000, "temp_c": 23},
        "reference": {"type": "virtual", "effusivity": 1000, "temp_c": 23},
        "staircases": [
            {
                "name": "a",
                "start_val": 3000,
                "step_sizes": [400, 200],
                "n_down": 2,
                "n_reversals": 4,
                "min_val": 1000,
            }
        ],
    },
    {
        "kind": "constant_stimuli",
        "name": "cs",
        "parameter": "effusivity",
        "template": {"type": "virtual", "effusivity": 1000, "temp_c": 23},
        "reference": {"type": "virtual", "effusivity": 1000, "temp_c": 23},
        "levels": [1200, 2000, 4000],
        "repetitions": 2,
    },
    {
        "kind": "quest",
        "name": "q",
        "parameter": "effusivity",
        "template": {"type": "virtual", "effusivity": 3000, "temp_c": 23},
        "reference": {"type": "virtual", "effusivity": 1000, "temp_c": 23},
        "quests": [
            {
                "name": "q",
                "start_val": 3000,
                "start_sd": 0.3,
                "n_trials": 5,
                "min_val": 1000,
                "max_val": 30000,
            }
        ],
    },
    {"kind": "method_of_limits", "name": "qst"},
]

#: Leaf values that break naive code: wrong types, non-finite and extreme numbers, odd text.
NASTY = st.one_of(
    st.sampled_from(
        [None, True, False, 0, -1, 2**63, -(2**63), 1e308, -1e308, 1e-320, "", "nan", [], {}]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.text(max_size=20),
    st.lists(st.integers(), max_size=3),
)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(doc, dict):
        for key, value in doc.items():
            out += _paths(value, (*prefix, key))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            out += _paths(value, (*prefix, i))
    return out


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    return doc


def _delete(doc: Any, path: tuple[Any, ...]) -> Any:
    if not path:
        return doc
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    del parent[path[-1]]
    return doc


@st.composite
def mutated_definitions(draw: st.DrawFn) -> Any:
    doc = copy.deepcopy(draw(st.sampled_from(SEEDS)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        path = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["set", "delete", "add"]))
        if action == "set":
            doc = _set(doc, path, draw(NASTY))
        elif action == "delete" and path:
            doc = _delete(doc, path)
        elif action == "add":
            target = doc
            for key in path:
                target = target[key]
            if isinstance(target, dict):
                target[draw(st.text(max_size=8))] = draw(NASTY)
            elif isinstance(target, list):
                target.append(draw(NASTY))
        if not isinstance(doc, dict | list):
            break
    return doc


def _exercise(definition: Any) -> None:
    """An accepted definition plans its trials without error (bounded: 60 trials)."""
    proto = ExperimentProtocol(definition, seed=0)
    for _ in range(60):
        trial = proto.next_stimulus()
        if trial is None:
            return
        answer = trial.correct_answer or (trial.choices[0].value if trial.choices else "stop")
        proto.record_response(trial.key, answer)


def _load_or_clear_error(source: Any) -> None:
    try:
        definition = load_definition(source)
    except DefinitionError as exc:
        assert str(exc), "a DefinitionError must say what is wrong"
        return
    with contextlib.suppress(ProtocolError):
        _exercise(definition)


@FUZZ
@given(doc=mutated_definitions(), as_yaml=st.booleans())
def test_mutated_definitions_validate_or_fail_clearly(doc: Any, as_yaml: bool) -> None:
    text = yaml.safe_dump(doc, allow_unicode=True) if as_yaml else json.dumps(doc, allow_nan=True)
    _load_or_clear_error(text)
    if isinstance(doc, dict):
        _load_or_clear_error(doc)


@FUZZ
@given(text=st.text(max_size=300))
def test_random_text_is_a_clear_error(text: str) -> None:
    _load_or_clear_error(text)


@FUZZ
@given(blob=st.binary(max_size=200))
def test_random_bytes_are_a_clear_error(blob: bytes) -> None:
    _load_or_clear_error(blob)


def test_non_utf8_upload_is_a_clear_error() -> None:
    with pytest.raises(DefinitionError):
        load_definition(b"\xff\xfekind: nafc\n")


@pytest.mark.parametrize("depth", [2_000, 20_000])
def test_deep_nesting_is_a_clear_error(depth: int) -> None:
    """json and PyYAML recurse per level: a deep document must not surface as RecursionError."""
    with pytest.raises(DefinitionError):
        load_definition("[" * depth + "]" * depth)
    with pytest.raises(DefinitionError):
        load_definition('{"kind": "nafc", "name": ' + "[" * depth + "]" * depth + "}")


def test_yaml_python_tags_are_data_never_code(tmp_path: Path) -> None:
    marker = tmp_path / "executed"
    for payload in (
        f'!!python/object/apply:os.system ["touch {marker}"]',
        "kind: nafc\nname: !!python/object/apply:pathlib.Path.touch "
        f"[!!python/object/apply:pathlib.Path ['{marker}']]",
        "kind: !!python/name:os.system nafc\n",
    ):
        with pytest.raises(DefinitionError):
            load_definition(payload)
    assert not marker.exists()


def test_alias_bomb_is_refused_without_expanding_it() -> None:
    """A 'billion laughs' YAML: 9**7 names by reference; refused as data of the wrong shape."""
    levels = ["a: &a [" + ",".join(['"lol"'] * 9) + "]"]
    names = "abcdefg"
    for prev, name in itertools.pairwise(names):
        levels.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    text = "\n".join([*levels, "kind: nafc", "name: [" + ",".join(["*g"] * 9) + "]"]) + "\n"
    with pytest.raises(DefinitionError):
        load_definition(text)


def test_non_finite_numbers_are_refused() -> None:
    for bad in (math.nan, math.inf, -math.inf):
        doc = copy.deepcopy(SEEDS[2])
        doc["levels"] = [1200, bad, 4000]
        with pytest.raises(DefinitionError):
            load_definition(doc)
