"""Protocol state machines: planning, randomisation, counterbalancing, correctness, adaptivity."""

from __future__ import annotations

import math
from collections import Counter
from itertools import pairwise
from typing import Any

import pytest

from server.experiments.definitions import DefinitionError, load_definition
from server.experiments.plan import block_order, williams_square
from server.experiments.protocols import ExperimentProtocol, ProtocolError, ProtocolStatus
from server.experiments.stimuli import VirtualStimulus, material_with_effusivity

COPPER = {"type": "virtual", "material": "copper", "temp_c": 23.0}
OAK = {"type": "virtual", "material": "oak", "temp_c": 23.0}
GLASS = {"type": "virtual", "material": "glass", "temp_c": 23.0}


def nafc(**extra: Any) -> dict[str, Any]:
    return {
        "kind": "nafc",
        "name": "which is metal",
        "conditions": [
            {"name": "cu-oak", "target": COPPER, "foils": [OAK], "repetitions": 10},
            {"name": "cu-glass", "target": COPPER, "foils": [GLASS], "repetitions": 10},
        ],
        **extra,
    }


def drain(proto: ExperimentProtocol, answer: Any = None) -> list[Any]:
    out = []
    while (trial := proto.next_stimulus()) is not None:
        out.append(trial)
        given = answer(trial) if answer else trial.correct_answer or trial.choices[0].value
        proto.record_response(trial.key, given)
    assert proto.status is ProtocolStatus.FINISHED
    return out


def test_catalogue_names_exist() -> None:
    for s in (COPPER, OAK, GLASS):
        VirtualStimulus.model_validate(s)


def test_nafc_plan_is_complete_seeded_and_correct() -> None:
    d = load_definition(nafc())
    trials = drain(ExperimentProtocol(d, seed=7))
    assert len(trials) == 20
    assert Counter(t.condition for t in trials) == {"cu-oak": 10, "cu-glass": 10}
    for t in trials:
        target_pos = int(t.correct_answer) - 1
        assert t.stimuli[target_pos].material == "copper"
        assert [c.value for c in t.choices] == ["1", "2"]
    again = drain(ExperimentProtocol(d, seed=7))
    assert [t.stimuli for t in again] == [t.stimuli for t in trials]
    other = drain(ExperimentProtocol(d, seed=8))
    assert [t.stimuli for t in other] != [t.stimuli for t in trials]


def test_one_trial_outstanding_and_wrong_key() -> None:
    proto = ExperimentProtocol(load_definition(nafc()), seed=1)
    first = proto.next_stimulus()
    assert first is not None and proto.status is ProtocolStatus.WAITING
    assert proto.next_stimulus() is None
    with pytest.raises(ProtocolError):
        proto.record_response(first.key + 1, "1")
    assert proto.record_response(first.key, first.correct_answer or "") is True


def test_practice_first_blocks_and_counterbalancing() -> None:
    d = load_definition(
        nafc(
            design={
                "blocks": [
                    {"name": "ff", "coupling": "flux-flux"},
                    {"name": "ft", "coupling": "flux-temperature"},
                    {"name": "tt", "coupling": "temperature-temperature"},
                ],
                "counterbalance": "latin",
                "practice_trials": 3,
            }
        )
    )
    trials = drain(ExperimentProtocol(d, seed=1, counterbalance_index=1))
    assert [t.practice for t in trials[:3]] == [True] * 3 and not any(
        t.practice for t in trials[3:]
    )
    blocks = list(dict.fromkeys(t.block_name for t in trials[3:]))
    assert blocks == [["ff", "ft", "tt"][i] for i in williams_square(3)[1]]
    assert {t.coupling for t in trials if t.block_name == "ft"} == {"flux-temperature"}


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_williams_square_is_balanced(n: int) -> None:
    rows = williams_square(n)
    for row in rows:
        assert sorted(row) == list(range(n))
    follows = Counter(pair for row in rows for pair in pairwise(row))
    assert len(set(follows.values())) == 1 and len(follows) == n * (n - 1)


def test_reverse_counterbalancing() -> None:
    import random

    assert block_order(3, "reverse", 0, random.Random(0)) == [0, 1, 2]
    assert block_order(3, "reverse", 1, random.Random(0)) == [2, 1, 0]


def test_same_different_and_identification() -> None:
    sd = load_definition(
        {
            "kind": "same_different",
            "name": "sd",
            "pairs": [
                {"a": COPPER, "b": COPPER, "repetitions": 4},
                {"a": COPPER, "b": OAK, "repetitions": 4},
            ],
        }
    )
    trials = drain(ExperimentProtocol(sd, seed=2))
    assert Counter(t.correct_answer for t in trials) == {"same": 4, "different": 4}
    ident = load_definition(
        {
            "kind": "identification",
            "name": "id",
            "items": [
                {"answer": "metal", "stimulus": COPPER, "repetitions": 3},
                {"answer": "wood", "stimulus": OAK, "repetitions": 3},
            ],
        }
    )
    proto = ExperimentProtocol(ident, seed=3)
    trials = drain(proto, answer=lambda t: "metal")
    assert [c.value for c in trials[0].choices] == ["metal", "wood"]
    assert len(trials) == 6 and all(len(t.stimuli) == 1 for t in trials)


def test_constant_stimuli_2afc_correct_interval() -> None:
    d = load_definition(
        {
            "kind": "constant_stimuli",
            "name": "cs",
            "parameter": "effusivity",
            "template": {"type": "virtual", "effusivity": 1000, "temp_c": 23},
            "reference": {"type": "virtual", "effusivity": 1000, "temp_c": 23},
            "levels": [1200, 2000, 4000],
            "repetitions": 5,
        }
    )
    trials = drain(ExperimentProtocol(d, seed=4))
    assert Counter(t.intensity for t in trials) == {1200: 5, 2000: 5, 4000: 5}
    for t in trials:
        right = t.stimuli[int(t.correct_answer) - 1]
        assert right.effusivity == t.intensity  # the higher-effusivity interval is right


def test_staircase_protocol_adapts_and_practice_does_not_feed_it() -> None:
    d = load_definition(
        {
            "kind": "staircase",
            "name": "st",
            "parameter": "effusivity",
            "template": {"type": "virtual", "effusivity": 3000, "temp_c": 23},
            "reference": {"type": "virtual", "effusivity": 1000, "temp_c": 23},
            "design": {"practice_trials": 2},
            "staircases": [
                {
                    "name": "a",
                    "start_val": 3000,
                    "step_sizes": [400, 200],
                    "n_down": 2,
                    "n_reversals": 6,
                    "min_val": 1000,
                },
                {
                    "name": "b",
                    "start_val": 5000,
                    "step_sizes": [400, 200],
                    "n_down": 2,
                    "n_reversals": 6,
                    "min_val": 1000,
                },
            ],
        }
    )
    proto = ExperimentProtocol(d, seed=5)
    # observer: right when the difference exceeds 800, else chance-free wrong
    trials = drain(
        proto,
        answer=lambda t: (
            t.correct_answer
            if (t.intensity or 0) - 1000 > 800
            else ("1" if t.correct_answer == "2" else "2")
        ),
    )
    assert [t.staircase for t in trials[:2]] == [None, None]
    summary = proto.summary()["blocks"][-1]["handlers"]
    for name in ("a", "b"):
        assert summary[name]["finished"]
        assert 1600 <= summary[name]["threshold"] <= 2200  # the boundary 1800 +- the last step
    assert {t.staircase for t in trials[2:]} == {"a", "b"}


def test_quest_protocol_runs() -> None:
    d = load_definition(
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
                    "n_trials": 12,
                    "min_val": 1000,
                    "max_val": 30000,
                }
            ],
        }
    )
    trials = drain(ExperimentProtocol(d, seed=6))
    assert len(trials) == 12 and all(1000 <= (t.intensity or 0) <= 30000 for t in trials)


def test_method_of_limits_plan() -> None:
    d = load_definition({"kind": "method_of_limits", "name": "qst"})
    trials = drain(ExperimentProtocol(d), answer=lambda t: "stop")
    assert [t.ramp.direction for t in trials] == ["cold"] * 3 + ["warm"] * 3
    ramp = trials[0].ramp
    assert ramp.baseline_c == 32.0 and ramp.setpoint_c(2.5) == pytest.approx(29.5)
    assert ramp.setpoint_c(1000) == ramp.cutoff_c == 15.0
    assert trials[0].correct_answer is None and trials[0].stimuli == ()


def test_bad_definitions_are_clear() -> None:
    with pytest.raises(DefinitionError, match="kind"):
        load_definition({"name": "x"})
    with pytest.raises(DefinitionError, match="unknown material"):
        load_definition(
            nafc(
                conditions=[
                    {
                        "name": "c",
                        "target": {"type": "virtual", "material": "unobtainium"},
                        "foils": [OAK],
                    }
                ]
            )
        )
    with pytest.raises(DefinitionError, match="cutoff"):
        load_definition({"kind": "method_of_limits", "name": "m", "cutoff_cold_c": 33})
    with pytest.raises(DefinitionError, match="baseline_c"):
        load_definition({"kind": "method_of_limits", "name": "m", "baseline_c": 45})
    with pytest.raises(DefinitionError, match=r"neither JSON nor YAML|mapping"):
        load_definition("[: bad")
    yaml_text = "kind: identification\nname: y\nitems:\n" + "".join(
        f"  - answer: {a}\n    stimulus: {{type: physical, label: {a} block}}\n"
        for a in ("metal", "wood")
    )
    assert load_definition(yaml_text).kind == "identification"


def test_material_with_effusivity_is_exact() -> None:
    for e in (50.0, 700.0, 2400.0, 30000.0):
        m = material_with_effusivity(e)
        assert math.sqrt(m.conductivity * m.density * m.specific_heat) == pytest.approx(e)
