"""Protocols as pure state machines: `next_stimulus()`, `record_response()`, `status`.

`ExperimentProtocol(definition, seed, counterbalance_index)` turns a validated definition into a
sequence of `PlannedTrial`s. Fixed designs (N-AFC, same-different, identification, constant
stimuli, method of limits) are planned per block up front; adaptive ones (staircases, QUEST)
decide each level from the answers so far, with a fresh set of handlers in every block.

Invariants:
- At most one trial is outstanding; `next_stimulus()` returns None while one is (status WAITING)
  and when the protocol is done (status FINISHED).
- `record_response(key, answer)` books the answer of the outstanding trial and returns whether
  it was correct (None where correctness does not apply); `skip(key)` drops it (a staircase then
  re-issues the same level), `repeat` is the runner's business (it re-presents the same plan).
- Practice trials come first, are flagged, and never feed a staircase or QUEST.

No I/O, no clock: all randomness comes from `random.Random(seed)`.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

from server.experiments.definitions import (
    BlockSpec,
    Choice,
    ConstantStimuliDefinition,
    DefinitionModel,
    IdentificationDefinition,
    MethodOfLimitsDefinition,
    NafcDefinition,
    QuestDefinition,
    SameDifferentDefinition,
    StaircaseDefinition,
)
from server.experiments.errors import ExperimentError
from server.experiments.plan import (
    AnyStimulus,
    PlannedTrial,
    RampPlan,
    block_order,
    interval_choices,
    iti_for,
)
from server.experiments.quest import Quest
from server.experiments.staircase import Staircase
from server.experiments.stimuli import parameter_value, with_parameter

YES_NO = (Choice(value="yes", label="yes"), Choice(value="no", label="no"))
SAME_DIFFERENT = (Choice(value="same", label="same"), Choice(value="different", label="different"))
STOP = (Choice(value="stop", label="stop"),)


class ProtocolStatus(StrEnum):
    READY = "ready"  # next_stimulus() will return a trial
    WAITING = "waiting"  # a trial is outstanding
    FINISHED = "finished"


class ProtocolError(ExperimentError):
    """A response or skip for a trial that is not the outstanding one."""


@dataclass(frozen=True)
class TrialSpec:
    """A trial before it is placed in a block (what varies between trials)."""

    condition: str
    stimuli: tuple[AnyStimulus, ...]
    choices: tuple[Choice, ...]
    correct_answer: str | None
    staircase: str | None = None
    intensity: float | None = None
    ramp: RampPlan | None = None
    extra: tuple[tuple[str, Any], ...] = ()


Handler = Staircase | Quest


class ExperimentProtocol:
    def __init__(self, definition: DefinitionModel, seed: int = 0, counterbalance_index: int = 0):
        self.definition = definition
        self.rng = random.Random(seed)
        self.seed = seed
        order = block_order(
            len(definition.design.blocks),
            definition.design.counterbalance,
            counterbalance_index,
            self.rng,
        )
        self.block_order = order
        self._blocks: list[tuple[BlockSpec, bool]] = []
        if definition.design.practice_trials:
            self._blocks.append((BlockSpec(name="practice"), True))
        for i in order:
            spec = definition.design.blocks[i]
            self._blocks.extend((spec, False) for _ in range(spec.repetitions))
        self._block_pos = -1
        self._queue: list[TrialSpec] = []
        self._handlers: dict[str, Handler] = {}
        self._index_in_block = 0
        self._key = 0
        self._outstanding: PlannedTrial | None = None
        self._finished = False
        self.history: list[dict[str, Any]] = []  # per block: handlers' results
        self._advance_block()

    # -- public state machine ---------------------------------------------------------------
    @property
    def status(self) -> ProtocolStatus:
        if self._outstanding is not None:
            return ProtocolStatus.WAITING
        return ProtocolStatus.FINISHED if self._finished else ProtocolStatus.READY

    @property
    def outstanding(self) -> PlannedTrial | None:
        return self._outstanding

    @property
    def block_names(self) -> list[str]:
        return [b.name for b, _ in self._blocks]

    def upcoming_stimuli(self) -> list[AnyStimulus]:
        """The stimuli of the current block's trials still to come (and a reference), distinct,
        for the station to prepare ahead (server.experiments.station `prepare`). An adaptive
        procedure's next levels are not known yet: only its reference is listed."""
        seen: dict[str, AnyStimulus] = {}
        specs = list(self._queue)
        stimuli = [x for spec in specs for x in spec.stimuli]
        reference = getattr(self.definition, "reference", None)
        if reference is not None:
            stimuli.append(reference)
        for stimulus in stimuli:
            seen.setdefault(repr(stimulus), stimulus)
        return list(seen.values())

    def next_stimulus(self) -> PlannedTrial | None:
        if self._outstanding is not None or self._finished:
            return None
        while True:
            spec = self._next_spec()
            if spec is not None:
                break
            if not self._advance_block():
                self._finished = True
                return None
        block, practice = self._blocks[self._block_pos]
        timing = self.definition.timing
        prompt = self.definition.prompt
        trial = PlannedTrial(
            key=self._key,
            block_index=self._block_pos,
            block_name=block.name,
            index_in_block=self._index_in_block,
            practice=practice,
            coupling=block.coupling,
            condition=spec.condition,
            stimuli=spec.stimuli,
            question=prompt.question,
            choices=spec.choices,
            confidence=prompt.confidence,
            correct_answer=spec.correct_answer,
            stimulus_window_s=timing.stimulus_window_s,
            interval_gap_s=timing.interval_gap_s,
            iti_s=iti_for(self.definition, self.rng),
            response_timeout_s=timing.response_timeout_s,
            contact_timeout_s=timing.contact_timeout_s,
            staircase=spec.staircase,
            intensity=spec.intensity,
            ramp=spec.ramp,
            extra=dict(spec.extra),
        )
        self._key += 1
        self._index_in_block += 1
        self._outstanding = trial
        return trial

    def record_response(self, key: int, answer: str, value: float | None = None) -> bool | None:
        """Book the outstanding trial's answer; return its correctness (None: not applicable)."""
        trial = self._take(key)
        correct = None if trial.correct_answer is None else answer == trial.correct_answer
        if trial.staircase is not None and trial.intensity is not None:
            self._handlers[trial.staircase].add_response(bool(correct), trial.intensity)
        return correct

    def record_timeout(self, key: int) -> None:
        """The subject did not answer: like a skip (a staircase re-issues the level)."""
        self.skip(key)

    def skip(self, key: int) -> None:
        trial = self._take(key)
        if trial.staircase is not None:
            self._handlers[trial.staircase].cancel_pending()

    def abort(self) -> None:
        if self._outstanding is not None:
            self.skip(self._outstanding.key)
        self._finished = True

    def summary(self) -> dict[str, Any]:
        """Per block, each staircase's/QUEST's track and threshold (for reports and exports)."""
        return {"blocks": [*self.history, *self._handler_summary()]}

    # -- internals ----------------------------------------------------------------------------
    def _take(self, key: int) -> PlannedTrial:
        if self._outstanding is None or self._outstanding.key != key:
            want = None if self._outstanding is None else self._outstanding.key
            raise ProtocolError(f"trial {key} is not outstanding (outstanding: {want})")
        trial, self._outstanding = self._outstanding, None
        return trial

    def _handler_summary(self) -> list[dict[str, Any]]:
        if not self._handlers or self._block_pos < 0:
            return []
        block, _ = self._blocks[self._block_pos]
        out: dict[str, Any] = {"block": block.name, "block_index": self._block_pos}
        stairs = {}
        for name, h in self._handlers.items():
            entry: dict[str, Any] = {
                "intensities": list(h.intensities),
                "responses": list(h.data),
                "finished": h.finished,
            }
            if isinstance(h, Staircase):
                k = self._stair_spec(name).threshold_reversals
                entry["reversal_intensities"] = list(h.reversal_intensities)
                entry["threshold"] = h.threshold(k)
            else:
                entry["threshold"] = h.estimate()
                entry["sd"] = h.sd()
            stairs[name] = entry
        out["handlers"] = stairs
        return [out]

    def _stair_spec(self, name: str) -> Any:
        definition = self.definition
        assert isinstance(definition, StaircaseDefinition)
        return next(s for s in definition.staircases if s.name == name)

    def _advance_block(self) -> bool:
        self.history.extend(self._handler_summary())
        self._block_pos += 1
        self._index_in_block = 0
        self._handlers = {}
        if self._block_pos >= len(self._blocks):
            return False
        _block, practice = self._blocks[self._block_pos]
        specs = self._fixed_specs()
        if practice:
            pool = specs or [self._level_spec(self._practice_level(), None)]
            self._queue = [
                self.rng.choice(pool) for _ in range(self.definition.design.practice_trials)
            ]
            self._queue = [replace(s, staircase=None) for s in self._queue]
        elif specs:
            self._queue = specs
        else:
            self._queue = []
            self._handlers = self._make_handlers()
        return True

    def _next_spec(self) -> TrialSpec | None:
        if self._queue:
            return self._queue.pop(0)
        ready = [n for n, h in self._handlers.items() if not h.finished]
        if not ready:
            return None
        name = self.rng.choice(ready)
        return self._level_spec(self._handlers[name].next_intensity(), name)

    def _practice_level(self) -> float:
        d = self.definition
        if isinstance(d, StaircaseDefinition):
            return d.staircases[0].start_val
        assert isinstance(d, QuestDefinition)
        return d.quests[0].start_val

    def _make_handlers(self) -> dict[str, Handler]:
        d = self.definition
        if isinstance(d, StaircaseDefinition):
            return {s.name: s.handler() for s in d.staircases}
        if isinstance(d, QuestDefinition):
            return {q.name: q.handler() for q in d.quests}
        return {}

    def _shuffled(self, specs: list[TrialSpec]) -> list[TrialSpec]:
        if self.definition.design.randomize:
            self.rng.shuffle(specs)
        return specs

    def _fixed_specs(self) -> list[TrialSpec]:
        d = self.definition
        custom = d.prompt.choices
        specs: list[TrialSpec] = []
        if isinstance(d, NafcDefinition):
            n = len(d.conditions[0].foils) + 1
            choices = interval_choices(n, custom)
            for nafc in d.conditions:
                for _ in range(nafc.repetitions):
                    foils = list(nafc.foils)
                    self.rng.shuffle(foils)
                    pos = self.rng.randrange(n)
                    stimuli = (*foils[:pos], nafc.target, *foils[pos:])
                    specs.append(TrialSpec(nafc.name, stimuli, choices, str(pos + 1)))
            return self._shuffled(specs)
        if isinstance(d, SameDifferentDefinition):
            choices = tuple(custom) if custom else SAME_DIFFERENT
            for pair in d.pairs:
                same = pair.a == pair.b
                for _ in range(pair.repetitions):
                    first, second = (
                        (pair.a, pair.b) if self.rng.random() < 0.5 else (pair.b, pair.a)
                    )
                    cond = f"{pair.a.name}|{pair.b.name}"
                    answer = "same" if same else "different"
                    specs.append(TrialSpec(cond, (first, second), choices, answer))
            return self._shuffled(specs)
        if isinstance(d, IdentificationDefinition):
            answers = list(dict.fromkeys(item.answer for item in d.items))
            choices = tuple(custom) if custom else tuple(Choice(value=a, label=a) for a in answers)
            for item in d.items:
                for _ in range(item.repetitions):
                    specs.append(TrialSpec(item.answer, (item.stimulus,), choices, item.answer))
            return self._shuffled(specs)
        if isinstance(d, ConstantStimuliDefinition):
            for level in d.levels:
                specs.extend(self._level_spec(level, None) for _ in range(d.repetitions))
            return self._shuffled(specs)
        if isinstance(d, MethodOfLimitsDefinition):
            for ramp in d.ramps:
                cutoff = d.cutoff_cold_c if ramp.direction == "cold" else d.cutoff_warm_c
                plan = RampPlan(
                    ramp.direction,
                    d.baseline_c,
                    d.ramp_rate_c_per_s,
                    cutoff,
                    d.return_rate_c_per_s,
                    d.adapt_s,
                )
                specs.extend(
                    TrialSpec(ramp.direction, (), STOP, None, ramp=plan)
                    for _ in range(ramp.repetitions)
                )
            if d.shuffle_ramps:
                self.rng.shuffle(specs)
            return specs
        return []

    def _level_spec(self, level: float, staircase: str | None) -> TrialSpec:
        """A trial at `level` of the varied parameter (constant stimuli, staircase, QUEST)."""
        d = self.definition
        assert isinstance(d, ConstantStimuliDefinition | StaircaseDefinition | QuestDefinition)
        test = with_parameter(d.template, d.parameter, level)
        extra: tuple[tuple[str, Any], ...] = (("level", level), ("parameter", d.parameter))
        if d.reference is None:
            return TrialSpec(f"{level:.6g}", (test,), YES_NO, "yes", staircase, level, None, extra)
        ref_value = parameter_value(d.reference, d.parameter)
        test_first = self.rng.random() < 0.5
        stimuli = (test, d.reference) if test_first else (d.reference, test)
        test_pos = "1" if test_first else "2"
        ref_pos = "2" if test_first else "1"
        # A tie (or an unknown reference value) counts the test interval as right.
        test_right = ref_value is None or level == ref_value
        test_right = test_right or (level > (ref_value or 0.0)) == (d.correct_if == "higher")
        correct = test_pos if test_right else ref_pos
        choices = interval_choices(2, d.prompt.choices)
        extra = (*extra, ("test_interval", int(test_pos)), ("reference_value", ref_value))
        return TrialSpec(f"{level:.6g}", stimuli, choices, correct, staircase, level, None, extra)
