"""No adaptive level may step out of the varied parameter's range (issue 14 item 7).

A staircase of effusivity 100 in steps of 50 reached 0 on its third level and killed the
running session with a raw pydantic ValidationError. Now a staircase's or QUEST's levels are
clipped to [min_val, max_val], which default to the parameter's range and are written into the
stored definition; a definition that cannot run is refused at creation with the field named.
Hypothesis checks the invariant over the whole space of definitions that validate.
"""

from __future__ import annotations

import random
from typing import Any

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from server.experiments.definitions import DefinitionError, load_definition
from server.experiments.protocols import ExperimentProtocol
from server.experiments.stimuli import (
    EFFUSIVITY_MAX,
    EFFUSIVITY_MIN,
    OBJECT_TEMP_MAX_C,
    OBJECT_TEMP_MIN_C,
)

PARAMETER_RANGES = {
    "effusivity": (EFFUSIVITY_MIN, EFFUSIVITY_MAX),
    "temp_c": (OBJECT_TEMP_MIN_C, OBJECT_TEMP_MAX_C),
}

TEMPLATE = {"type": "virtual", "material": "pine", "temp_c": 23.0}


def staircase(stair: dict[str, Any], parameter: str = "effusivity", **extra: Any) -> dict:
    return {
        "kind": "staircase",
        "name": "stairs",
        "parameter": parameter,
        "template": {**TEMPLATE, parameter: stair["start_val"]},
        "staircases": [stair],
        **extra,
    }


def levels_of(definition: dict[str, Any], answers: random.Random, n: int = 80) -> list[float]:
    """Every level the protocol asks for over up to `n` trials answered at random."""
    proto = ExperimentProtocol(load_definition(definition), seed=answers.randrange(1 << 30))
    levels = []
    for _ in range(n):
        plan = proto.next_stimulus()
        if plan is None:
            break
        assert plan.intensity is not None
        levels.append(plan.intensity)
        for stim in plan.stimuli:  # what the station would be handed: valid by construction
            assert stim.model_validate(stim.model_dump()) == stim
        choice = plan.correct_answer if answers.random() < 0.8 else "2"
        proto.record_response(plan.key, choice or "1")
    return levels


def test_the_issues_staircase_is_clipped_and_says_so() -> None:
    definition = staircase(
        {"name": "s", "start_val": 100.0, "step_sizes": [50.0], "step_type": "lin"},
        reference={"type": "virtual", "effusivity": 20.0, "temp_c": 23.0},
    )
    stored = load_definition(definition).model_dump(mode="json")
    lo, hi = PARAMETER_RANGES["effusivity"]
    assert stored["staircases"][0]["min_val"] == lo and stored["staircases"][0]["max_val"] == hi
    # always right: 100 -> 50 -> 0 before; now the floor holds
    proto = ExperimentProtocol(load_definition(definition), seed=1)
    seen = []
    for _ in range(6):
        plan = proto.next_stimulus()
        assert plan is not None and plan.intensity is not None
        seen.append(plan.intensity)
        proto.record_response(plan.key, plan.correct_answer or "1")
    assert seen[:3] == [100.0, 50.0, lo] and min(seen) == lo


def test_a_definition_that_cannot_run_names_its_field() -> None:
    with pytest.raises(DefinitionError) as info:
        load_definition(staircase({"name": "s", "start_val": 100.0, "step_sizes": [0.0]}))
    assert any("step_sizes" in e["loc"] for e in info.value.errors), info.value.errors
    with pytest.raises(DefinitionError, match="min_val 500 is above max_val 200"):
        load_definition(
            staircase({"name": "s", "start_val": 300.0, "min_val": 500.0, "max_val": 200.0})
        )
    with pytest.raises(DefinitionError) as info:
        load_definition(staircase({"name": "s", "start_val": 100.0, "step_sizes": [float("nan")]}))
    assert any("step_sizes" in e["loc"] for e in info.value.errors)


finite = st.floats(allow_nan=False, allow_infinity=False)
stair_specs = st.fixed_dictionaries(
    {
        "name": st.just("s"),
        "start_val": st.one_of(finite, st.floats(1.0, 2e5)),
        "step_sizes": st.lists(st.floats(1e-3, 1e5), min_size=1, max_size=4),
        "step_type": st.sampled_from(["lin", "log", "db"]),
        "n_up": st.integers(1, 3),
        "n_down": st.integers(1, 3),
        "n_trials": st.integers(1, 60),
    },
    optional={
        "min_val": st.one_of(st.none(), st.floats(-100.0, 2e5)),
        "max_val": st.one_of(st.none(), st.floats(-100.0, 2e5)),
        "step_sizes_up": st.lists(st.floats(1e-3, 1e5), min_size=1, max_size=3),
    },
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    stair=stair_specs,
    parameter=st.sampled_from(["effusivity", "temp_c"]),
    with_reference=st.booleans(),
    seed=st.integers(0, 2**20),
)
@example(
    stair={"name": "s", "start_val": 100.0, "step_sizes": [50.0], "step_type": "lin",
           "n_up": 1, "n_down": 1, "n_trials": 10},
    parameter="effusivity", with_reference=True, seed=0,
)  # fmt: skip
def test_no_staircase_that_validates_steps_out_of_range(
    stair: dict[str, Any], parameter: str, with_reference: bool, seed: int
) -> None:
    lo, hi = PARAMETER_RANGES[parameter]
    extra = {"reference": {**TEMPLATE, parameter: (lo + hi) / 2}} if with_reference else {}
    definition = staircase(stair, parameter, **extra)
    if not lo <= stair["start_val"] <= hi:  # the template itself could not be built
        definition["template"] = TEMPLATE
    try:
        load_definition(definition)
    except DefinitionError:
        return  # refused at creation: fine, as long as what validates is safe
    for level in levels_of(definition, random.Random(seed)):
        assert lo <= level <= hi, (level, stair)


quest_specs = st.fixed_dictionaries(
    {
        "name": st.just("q"),
        "start_val": st.floats(1.0, 2e5),
        "start_sd": st.floats(0.01, 5.0),
        "n_trials": st.integers(1, 40),
        "method": st.sampled_from(["quantile", "mean", "mode"]),
        "log10_axis": st.booleans(),
        "grain": st.sampled_from([0.005, 0.01, 0.05, 0.2]),
    },
    optional={
        "min_val": st.one_of(st.none(), st.floats(-10.0, 2e5)),
        "max_val": st.one_of(st.none(), st.floats(-10.0, 2e5)),
        "range": st.floats(0.1, 50.0),
    },
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(quest=quest_specs, parameter=st.sampled_from(["effusivity", "temp_c"]), seed=st.integers())
def test_no_quest_that_validates_steps_out_of_range(
    quest: dict[str, Any], parameter: str, seed: int
) -> None:
    lo, hi = PARAMETER_RANGES[parameter]
    definition = {
        "kind": "quest",
        "name": "quest",
        "parameter": parameter,
        "template": TEMPLATE,
        "reference": {**TEMPLATE, parameter: (lo + hi) / 2},
        "quests": [quest],
    }
    try:
        load_definition(definition)
    except DefinitionError:
        return
    for level in levels_of(definition, random.Random(seed), n=40):
        assert lo <= level <= hi, (level, quest)
