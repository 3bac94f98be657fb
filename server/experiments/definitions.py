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

from server.experiments.stimuli import (
    EFFUSIVITY_MAX,
    EFFUSIVITY_MIN,
    OBJECT_TEMP_MAX_C,
    OBJECT_TEMP_MIN_C,
    Stimulus,
    VirtualStimulus,
)

COUPLING_NAMES = (
    "flux-flux",
    "flux-temperature",
    "temperature-temperature",
    "temperature-flux",
    "none",
)
#: Display temperature limits a ramp may reach, C (REFERENCES §3: display 15-43 C continuous;
#: the QST cut-offs 0 and 50 C are outside what this station allows).
DISPLAY_MIN_C = 15.0
DISPLAY_MAX_C = 43.0


#: libyaml's safe loader when present: the pure-Python one takes ~10 s of CPU to give up on a 4 kB
#: document of 2,000 nested `[` (a cheap denial of service on an upload); libyaml refuses deep
#: nesting at once. Both construct plain data only (no `!!python/...` tags).
_YAML_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class DefinitionError(ValueError):
    """A protocol definition that does not validate; `errors` lists each problem."""

    def __init__(self, message: str, errors: list[dict[str, Any]] | None = None) -> None:
        super().__init__(message)
        self.errors = errors or []


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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
        if self.coupling is not None and self.coupling not in COUPLING_NAMES:
            raise ValueError(f"coupling must be one of {COUPLING_NAMES}, not {self.coupling!r}")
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


class _Levels(_Base):
    parameter: Literal["effusivity", "temp_c"] = "effusivity"
    template: VirtualStimulus  # the varied stimulus; `parameter` is set per trial
    reference: Stimulus | None = None  # 2AFC against it; None: yes/no detection
    correct_if: Literal["higher", "lower"] = "higher"  # which interval is right in 2AFC

    def _check_range(self, values: list[float]) -> None:
        lo, hi = (
            (EFFUSIVITY_MIN, EFFUSIVITY_MAX)
            if self.parameter == "effusivity"
            else (OBJECT_TEMP_MIN_C, OBJECT_TEMP_MAX_C)
        )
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


class StairSpec(_Model):
    name: str = Field(min_length=1, max_length=64)
    start_val: float
    step_sizes: list[float] = Field(default_factory=lambda: [4.0], min_length=1)
    step_sizes_up: list[float] | None = None
    step_type: Literal["lin", "log", "db"] = "lin"
    n_up: int = Field(default=1, ge=1, le=10)
    n_down: int = Field(default=2, ge=1, le=10)
    n_reversals: int | None = Field(default=8, ge=1, le=200)
    n_trials: int | None = Field(default=None, ge=1, le=2000)
    stop: Literal["any", "all"] = "any"
    max_trials: int = Field(default=200, ge=1, le=2000)
    apply_initial_rule: bool = True
    min_val: float | None = None
    max_val: float | None = None
    threshold_reversals: int = Field(
        default=6, ge=1, le=200
    )  # threshold = mean of the last k reversals


class StaircaseDefinition(_Levels):
    kind: Literal["staircase"] = "staircase"
    staircases: list[StairSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _stairs_ok(self) -> StaircaseDefinition:
        names = [s.name for s in self.staircases]
        if len(set(names)) != len(names):
            raise ValueError(f"staircase names must be unique: {names}")
        for s in self.staircases:
            self._check_range([v for v in (s.start_val, s.min_val, s.max_val) if v is not None])
            if s.n_reversals is None and s.n_trials is None:
                raise ValueError(f"staircase {s.name!r}: give n_reversals or n_trials")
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
    min_val: float | None = None
    max_val: float | None = None


class QuestDefinition(_Levels):
    kind: Literal["quest"] = "quest"
    quests: list[QuestSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _quests_ok(self) -> QuestDefinition:
        for q in self.quests:
            self._check_range([v for v in (q.start_val, q.min_val, q.max_val) if v is not None])
            if q.n_trials is None and q.stop_interval is None:
                raise ValueError(f"quest {q.name!r}: give n_trials or stop_interval")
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
