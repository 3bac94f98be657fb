"""Protocol definitions as data: JSON or YAML, validated here, stored versioned in `protocols`.

One model per kind (the `kind` field discriminates):

- `nafc`              N-alternative forced choice: each condition is a target and N-1 foils,
                      presented in random order; "which felt colder?" -> the target's interval.
- `same_different`    pairs presented in turn; the answer is "same" or "different".
- `identification`    one stimulus per trial; the answer names it (confusion matrix).
- `constant_stimuli`  fixed levels of one parameter x repetitions, 2AFC against a reference
                      (`reference` given) or yes/no detection (no reference).
- `staircase`         interleaved transformed up-down staircases (`staircase.Staircase`).
- `quest`             QUEST (`quest.Quest`), possibly several interleaved.
- `method_of_limits`  QST-style ramps of the display from a baseline until the subject stops it.

Common to all: `timing` (stimulus window, inter-trial interval, timeouts), `design` (blocks with a
coupling each, counterbalancing of block order across subjects, practice trials, randomisation),
and `prompt` (what the subject page shows: a question, the choices, an optional confidence scale).

`load_definition(text_or_dict)` parses JSON or YAML and raises `DefinitionError` with every
problem listed (pydantic's messages, with the field path).
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from server.control.schemes import COUPLING_CHOICES
from server.experiments.errors import ExperimentError
from server.experiments.quest import DEFAULT_DIM, Quest, QuestError
from server.experiments.staircase import Staircase
from server.experiments.stimuli import (
    EFFUSIVITY_MAX,
    EFFUSIVITY_MIN,
    OBJECT_TEMP_MAX_C,
    OBJECT_TEMP_MIN_C,
    Stimulus,
    VirtualStimulus,
)

#: Display temperature limits a ramp may reach, C (REFERENCES §3: display 15-43 C continuous;
#: the QST cut-offs 0 and 50 C are outside what this station allows).
DISPLAY_MIN_C = 15.0
DISPLAY_MAX_C = 43.0


#: libyaml's safe loader when present: the pure-Python one takes ~10 s of CPU to give up on a 4 kB
#: document of 2,000 nested `[` (a cheap denial of service on an upload); libyaml refuses deep
#: nesting at once. Both construct plain data only (no `!!python/...` tags).
_YAML_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class DefinitionError(ExperimentError, ValueError):
    """A protocol definition that does not validate; `errors` lists each problem."""

    def __init__(self, message: str, errors: list[dict[str, Any]] | None = None) -> None:
        super().__init__(message)
        self.errors = errors or []


class _Model(BaseModel):
    # No NaN or infinity anywhere in a definition: no protocol needs one, and a NaN step or
    # level would pass every `<`/`>` check and reach the station.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Choice(_Model):
    value: str = Field(min_length=1, max_length=128)
    label: str = Field(min_length=1, max_length=128)


class Confidence(_Model):
    """A rating scale shown after the answer, e.g. 1 (guess) .. 4 (sure)."""

    min: int = 1
    max: int = 4
    min_label: str = "guess"
    max_label: str = "sure"


class Prompt(_Model):
    question: str = Field(default="Which felt colder?", max_length=500)
    choices: list[Choice] | None = None  # None: derived from the kind (intervals, same/different)
    confidence: Confidence | None = None


class Timing(_Model):
    stimulus_window_s: float = Field(default=3.0, gt=0, le=120)
    iti_s: float = Field(default=5.0, ge=0, le=600)
    iti_jitter_s: float = Field(default=0.0, ge=0, le=60)  # uniform extra ITI, seeded
    interval_gap_s: float = Field(default=2.0, ge=0, le=120)  # between intervals of one trial
    response_timeout_s: float | None = Field(default=None, gt=0, le=600)
    contact_timeout_s: float | None = Field(default=None, gt=0, le=600)


class BlockSpec(_Model):
    name: str = Field(default="main", min_length=1, max_length=128)
    coupling: str | None = None  # None: the session's coupling
    repetitions: int = Field(default=1, ge=1, le=100)  # how often the block's trial set is repeated

    @model_validator(mode="after")
    def _coupling(self) -> BlockSpec:
        if self.coupling is not None and self.coupling not in COUPLING_CHOICES:
            raise ValueError(f"coupling must be one of {COUPLING_CHOICES}, not {self.coupling!r}")
        return self


class Design(_Model):
    blocks: list[BlockSpec] = Field(default_factory=lambda: [BlockSpec()], min_length=1)
    counterbalance: Literal["none", "reverse", "latin", "shuffle"] = "none"
    randomize: bool = True
    practice_trials: int = Field(default=0, ge=0, le=50)


class _Base(_Model):
    name: str = Field(min_length=1, max_length=128)
    description: str = ""
    timing: Timing = Field(default_factory=lambda: Timing())
    design: Design = Field(default_factory=lambda: Design())
    prompt: Prompt = Field(default_factory=lambda: Prompt())


class NafcCondition(_Model):
    name: str = Field(min_length=1, max_length=128)
    target: Stimulus
    foils: list[Stimulus] = Field(min_length=1, max_length=7)
    repetitions: int = Field(default=1, ge=1, le=500)


class NafcDefinition(_Base):
    kind: Literal["nafc"] = "nafc"
    conditions: list[NafcCondition] = Field(min_length=1)

    @model_validator(mode="after")
    def _same_n(self) -> NafcDefinition:
        if len({len(c.foils) for c in self.conditions}) != 1:
            raise ValueError("every condition needs the same number of foils (the N of N-AFC)")
        return self


class Pair(_Model):
    a: Stimulus
    b: Stimulus
    repetitions: int = Field(default=1, ge=1, le=500)


class SameDifferentDefinition(_Base):
    kind: Literal["same_different"] = "same_different"
    pairs: list[Pair] = Field(min_length=1)


class IdentificationItem(_Model):
    answer: str = Field(min_length=1, max_length=128)  # the answer value that names it
    stimulus: Stimulus
    repetitions: int = Field(default=1, ge=1, le=500)


class IdentificationDefinition(_Base):
    kind: Literal["identification"] = "identification"
    items: list[IdentificationItem] = Field(min_length=2)


#: The range each varied parameter may take (a virtual stimulus's own validation, stimuli.py).
PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "effusivity": (EFFUSIVITY_MIN, EFFUSIVITY_MAX),
    "temp_c": (OBJECT_TEMP_MIN_C, OBJECT_TEMP_MAX_C),
}
#: The most grid points a QUEST posterior may have (PsychoPy's default is 501): a tiny `grain`
#: over a wide `range` would otherwise allocate without bound at the session's start.
QUEST_MAX_GRID = 100_001


def _fill_bounds(data: Any, key: str) -> Any:
    """Adaptive handlers whose `min_val`/`max_val` are not given are bounded by the varied
    parameter's range, written into the definition, so that no level can step out of it
    (issue 14 item 7: effusivity 100 in steps of 50 reached 0 and killed the session) and the
    stored protocol says where its levels are clipped. Raw data in, raw data out (a `before`
    validator: anything malformed is left for the field validation to name)."""
    if not isinstance(data, dict) or not isinstance(data.get(key), list):
        return data
    bounds = PARAMETER_RANGES.get(data.get("parameter", "effusivity"))
    if bounds is None:
        return data
    filled = []
    for item in data[key]:
        if isinstance(item, dict):
            item = dict(item)
            for name, bound in zip(("min_val", "max_val"), bounds, strict=True):
                if item.get(name) is None:
                    item[name] = bound
        filled.append(item)
    return {**data, key: filled}


class _Levels(_Base):
    parameter: Literal["effusivity", "temp_c"] = "effusivity"
    template: VirtualStimulus  # the varied stimulus; `parameter` is set per trial
    reference: Stimulus | None = None  # 2AFC against it; None: yes/no detection
    correct_if: Literal["higher", "lower"] = "higher"  # which interval is right in 2AFC

    def _check_range(self, values: list[float]) -> None:
        lo, hi = PARAMETER_RANGES[self.parameter]
        bad = [v for v in values if not lo <= v <= hi]
        if bad:
            raise ValueError(f"{self.parameter} values {bad} outside [{lo}, {hi}]")


class ConstantStimuliDefinition(_Levels):
    kind: Literal["constant_stimuli"] = "constant_stimuli"
    levels: list[float] = Field(min_length=2)
    repetitions: int = Field(default=10, ge=1, le=500)

    @model_validator(mode="after")
    def _levels_ok(self) -> ConstantStimuliDefinition:
        self._check_range(self.levels)
        return self


PositiveStep = Annotated[float, Field(gt=0)]


class StairSpec(_Model):
    name: str = Field(min_length=1, max_length=64)
    start_val: float
    step_sizes: list[PositiveStep] = Field(default_factory=lambda: [4.0], min_length=1)
    step_sizes_up: list[PositiveStep] | None = Field(default=None, min_length=1)
    step_type: Literal["lin", "log", "db"] = "lin"
    n_up: int = Field(default=1, ge=1, le=10)
    n_down: int = Field(default=2, ge=1, le=10)
    n_reversals: int | None = Field(default=8, ge=1, le=200)
    n_trials: int | None = Field(default=None, ge=1, le=2000)
    stop: Literal["any", "all"] = "any"
    max_trials: int = Field(default=200, ge=1, le=2000)
    apply_initial_rule: bool = True
    # Levels are clipped to [min_val, max_val]; not given, the parameter's range (_fill_bounds).
    min_val: float | None = None
    max_val: float | None = None
    threshold_reversals: int = Field(
        default=6, ge=1, le=200
    )  # threshold = mean of the last k reversals

    def handler(self) -> Staircase:
        """The staircase this spec runs (ValueError when the values cannot run)."""
        return Staircase(
            start_val=self.start_val,
            step_sizes=list(self.step_sizes),
            step_sizes_up=None if self.step_sizes_up is None else list(self.step_sizes_up),
            n_up=self.n_up,
            n_down=self.n_down,
            step_type=self.step_type,
            n_reversals=self.n_reversals,
            n_trials=self.n_trials,
            stop=self.stop,
            max_trials=self.max_trials,
            apply_initial_rule=self.apply_initial_rule,
            min_val=self.min_val,
            max_val=self.max_val,
            name=self.name,
        )


def _check_bounds(kind: str, name: str, lo: float | None, hi: float | None) -> None:
    if lo is not None and hi is not None and lo > hi:
        raise ValueError(f"{kind} {name!r}: min_val {lo:g} is above max_val {hi:g}")


class StaircaseDefinition(_Levels):
    kind: Literal["staircase"] = "staircase"
    staircases: list[StairSpec] = Field(min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _bounds(cls, data: Any) -> Any:
        return _fill_bounds(data, "staircases")

    @model_validator(mode="after")
    def _stairs_ok(self) -> StaircaseDefinition:
        names = [s.name for s in self.staircases]
        if len(set(names)) != len(names):
            raise ValueError(f"staircase names must be unique: {names}")
        for s in self.staircases:
            self._check_range([v for v in (s.start_val, s.min_val, s.max_val) if v is not None])
            if s.n_reversals is None and s.n_trials is None:
                raise ValueError(f"staircase {s.name!r}: give n_reversals or n_trials")
            _check_bounds("staircase", s.name, s.min_val, s.max_val)
            try:
                s.handler()
            except ValueError as exc:
                raise ValueError(f"staircase {s.name!r}: {exc}") from exc
        return self


class QuestSpec(_Model):
    name: str = Field(min_length=1, max_length=64)
    start_val: float
    start_sd: float = Field(gt=0)
    p_threshold: float = Field(default=0.82, gt=0, lt=1)
    n_trials: int | None = Field(default=40, ge=1, le=2000)
    stop_interval: float | None = Field(default=None, gt=0)
    method: Literal["quantile", "mean", "mode"] = "quantile"
    beta: float = Field(default=3.5, gt=0)
    delta: float = Field(default=0.01, ge=0, lt=1)
    gamma: float = Field(default=0.5, ge=0, lt=1)
    grain: float = Field(default=0.01, gt=0)
    range: float | None = Field(default=None, gt=0)
    log10_axis: bool = True  # QUEST's Weibull lives on a log axis (psychopy QuestHandler)
    # Levels are clipped to [min_val, max_val]; not given, the parameter's range (_fill_bounds).
    min_val: float | None = None
    max_val: float | None = None

    def handler(self) -> Quest:
        """The QUEST this spec runs (QuestError when the values cannot run)."""
        return Quest(
            start_val=self.start_val,
            start_sd=self.start_sd,
            p_threshold=self.p_threshold,
            n_trials=self.n_trials,
            stop_interval=self.stop_interval,
            method=self.method,
            beta=self.beta,
            delta=self.delta,
            gamma=self.gamma,
            grain=self.grain,
            range=self.range,
            min_val=self.min_val,
            max_val=self.max_val,
            log10_axis=self.log10_axis,
            name=self.name,
        )


class QuestDefinition(_Levels):
    kind: Literal["quest"] = "quest"
    quests: list[QuestSpec] = Field(min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _bounds(cls, data: Any) -> Any:
        return _fill_bounds(data, "quests")

    @model_validator(mode="after")
    def _quests_ok(self) -> QuestDefinition:
        for q in self.quests:
            self._check_range([v for v in (q.start_val, q.min_val, q.max_val) if v is not None])
            if q.n_trials is None and q.stop_interval is None:
                raise ValueError(f"quest {q.name!r}: give n_trials or stop_interval")
            _check_bounds("quest", q.name, q.min_val, q.max_val)
            if (q.range / q.grain if q.range is not None else DEFAULT_DIM) > QUEST_MAX_GRID:
                raise ValueError(f"quest {q.name!r}: range / grain over {QUEST_MAX_GRID} points")
            try:
                q.handler()
            except QuestError as exc:
                raise ValueError(f"quest {q.name!r}: {exc}") from exc
        return self


class RampSpec(_Model):
    direction: Literal["cold", "warm"]
    repetitions: int = Field(default=3, ge=1, le=20)  # QST: 3 ramps per threshold


class MethodOfLimitsDefinition(_Base):
    """QST thermal thresholds (Rolke et al. 2006 DFNS protocol; Medoc Pathway manual).

    The display holds `baseline_c` for `adapt_s`, then ramps at `ramp_rate_c_per_s` towards the
    cut-off until the subject stops it (answer "stop"; the display temperature at that instant is
    the response value) or the cut-off is reached; it then returns at `return_rate_c_per_s`.
    """

    kind: Literal["method_of_limits"] = "method_of_limits"
    baseline_c: float = Field(default=32.0, ge=29.0, le=37.0)  # neutral zone, REFERENCES §3
    ramp_rate_c_per_s: float = Field(default=1.0, gt=0, le=10.0)
    return_rate_c_per_s: float = Field(default=1.0, gt=0, le=10.0)
    adapt_s: float = Field(default=2.0, ge=0, le=120)
    cutoff_cold_c: float = Field(default=DISPLAY_MIN_C, ge=DISPLAY_MIN_C, le=DISPLAY_MAX_C)
    cutoff_warm_c: float = Field(default=DISPLAY_MAX_C, ge=DISPLAY_MIN_C, le=DISPLAY_MAX_C)
    ramps: list[RampSpec] = Field(
        default_factory=lambda: [RampSpec(direction="cold"), RampSpec(direction="warm")],
        min_length=1,
    )
    shuffle_ramps: bool = False  # QST runs all cold, then all warm

    @model_validator(mode="after")
    def _cutoffs(self) -> MethodOfLimitsDefinition:
        if not self.cutoff_cold_c < self.baseline_c < self.cutoff_warm_c:
            raise ValueError("need cutoff_cold_c < baseline_c < cutoff_warm_c")
        return self


Definition = Annotated[
    NafcDefinition
    | SameDifferentDefinition
    | IdentificationDefinition
    | ConstantStimuliDefinition
    | StaircaseDefinition
    | QuestDefinition
    | MethodOfLimitsDefinition,
    Field(discriminator="kind"),
]
DefinitionModel = (
    NafcDefinition
    | SameDifferentDefinition
    | IdentificationDefinition
    | ConstantStimuliDefinition
    | StaircaseDefinition
    | QuestDefinition
    | MethodOfLimitsDefinition
)
_ADAPTER: TypeAdapter[DefinitionModel] = TypeAdapter(Definition)
KINDS = (
    "nafc",
    "same_different",
    "identification",
    "constant_stimuli",
    "staircase",
    "quest",
    "method_of_limits",
)


def load_definition(source: str | bytes | dict[str, Any]) -> DefinitionModel:
    """Parse a definition from JSON/YAML text or a dict; `DefinitionError` lists every problem."""
    data: Any
    if isinstance(source, dict):
        data = source
    else:
        try:
            text = source.decode() if isinstance(source, bytes) else source
        except UnicodeDecodeError as exc:
            raise DefinitionError(f"not UTF-8 text: {exc}") from exc
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, RecursionError):
            try:
                data = yaml.load(text, Loader=_YAML_LOADER)  # a safe loader (see above)
            except yaml.YAMLError as exc:
                raise DefinitionError(f"neither JSON nor YAML: {exc}") from exc
            except RecursionError as exc:  # both parsers recurse per nesting level
                raise DefinitionError("nested too deeply to be a protocol definition") from exc
    if not isinstance(data, dict):
        raise DefinitionError("a protocol definition must be a mapping with a 'kind'")
    if data.get("kind") not in KINDS:
        raise DefinitionError(f"'kind' must be one of {KINDS}, not {data.get('kind')!r}")
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as exc:
        errors = [
            {"loc": [str(p) for p in e["loc"]], "msg": e["msg"], "type": e["type"]}
            for e in exc.errors()
        ]
        lines = "; ".join(f"{'.'.join(e['loc'])}: {e['msg']}" for e in errors)
        raise DefinitionError(f"invalid protocol definition: {lines}", errors) from exc


def definition_to_dict(definition: DefinitionModel) -> dict[str, Any]:
    return definition.model_dump(mode="json")
