"""Planned trials and the design machinery: seeded randomisation, blocks, counterbalancing.

A `PlannedTrial` is everything the runner needs to present one trial: its stimuli in
presentation order (or a ramp), the prompt and choices for the subject, the correct answer, the
timing, and where it sits (block, practice, staircase and intensity). It is plain frozen data.

Counterbalancing permutes the *order of blocks* across subjects by the session's
`counterbalance_index`: "reverse" (ABBA across subjects: odd indices reversed), "latin" (a
Williams balanced Latin square: every block follows every other equally often; for an odd number
of blocks the square has 2n rows, Williams 1949), "shuffle" (seeded), or "none".
All randomness comes from one `random.Random(seed)`: a seed reproduces a session exactly.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any, Literal

from server.experiments.definitions import Choice, Confidence, DefinitionModel
from server.experiments.stimuli import PhysicalStimulus, VirtualStimulus

AnyStimulus = PhysicalStimulus | VirtualStimulus
ORDINALS = ("first", "second", "third", "fourth", "fifth", "sixth", "seventh", "eighth")


@dataclass(frozen=True)
class RampPlan:
    """A method-of-limits ramp of the display (temperatures in C, rates in C/s)."""

    direction: Literal["cold", "warm"]
    baseline_c: float
    rate_c_per_s: float
    cutoff_c: float
    return_rate_c_per_s: float
    adapt_s: float

    def setpoint_c(self, elapsed_s: float) -> float:
        """The display setpoint `elapsed_s` into the ramp, stopping at the cut-off."""
        sign = -1.0 if self.direction == "cold" else 1.0
        value = self.baseline_c + sign * self.rate_c_per_s * max(0.0, elapsed_s)
        return max(value, self.cutoff_c) if sign < 0 else min(value, self.cutoff_c)

    @property
    def duration_s(self) -> float:
        """Time from baseline to the cut-off."""
        return abs(self.cutoff_c - self.baseline_c) / self.rate_c_per_s


@dataclass(frozen=True)
class PlannedTrial:
    key: int
    block_index: int
    block_name: str
    index_in_block: int
    practice: bool
    coupling: str | None
    condition: str
    stimuli: tuple[AnyStimulus, ...]
    question: str
    choices: tuple[Choice, ...]
    confidence: Confidence | None
    correct_answer: str | None
    stimulus_window_s: float
    interval_gap_s: float
    iti_s: float
    response_timeout_s: float | None = None
    contact_timeout_s: float | None = None
    staircase: str | None = None
    intensity: float | None = None
    ramp: RampPlan | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> Literal["intervals", "ramp"]:
        return "ramp" if self.ramp is not None else "intervals"

    def stimulus_json(self) -> dict[str, Any]:
        """What goes into `trials.stimulus` (experimenter-side: never sent to the subject)."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "intervals": [s.model_dump(mode="json") for s in self.stimuli],
            "labels": [s.name for s in self.stimuli],
            "effusivities": [s.effusivity_value for s in self.stimuli],
            **self.extra,
        }
        if self.ramp is not None:
            out["ramp"] = {
                "direction": self.ramp.direction,
                "baseline_c": self.ramp.baseline_c,
                "rate_c_per_s": self.ramp.rate_c_per_s,
                "cutoff_c": self.ramp.cutoff_c,
                "return_rate_c_per_s": self.ramp.return_rate_c_per_s,
                "adapt_s": self.ramp.adapt_s,
            }
        return out

    def subject_prompt(self) -> dict[str, Any]:
        """The only trial information the subject page receives: question and choices."""
        return {
            "question": self.question,
            "choices": [{"value": c.value, "label": c.label} for c in self.choices],
            "confidence": None if self.confidence is None else self.confidence.model_dump(),
        }


def interval_choices(n: int, custom: list[Choice] | None) -> tuple[Choice, ...]:
    """Choices "1".."n" for an n-interval trial (labels from the definition if it gives n)."""
    if custom is not None and len(custom) == n:
        return tuple(Choice(value=str(i + 1), label=c.label) for i, c in enumerate(custom))
    return tuple(Choice(value=str(i + 1), label=ORDINALS[i]) for i in range(n))


def williams_square(n: int) -> list[list[int]]:
    """Rows of a Williams balanced Latin square of order n (2n rows when n is odd)."""
    if n <= 0:
        return []
    first = [0]
    lo, hi = 1, n - 1
    take_lo = True
    while len(first) < n:
        if take_lo:
            first.append(lo)
            lo += 1
        else:
            first.append(hi)
            hi -= 1
        take_lo = not take_lo
    rows = [[(x + r) % n for x in first] for r in range(n)]
    if n % 2 == 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def block_order(
    n_blocks: int, scheme: str, counterbalance_index: int, rng: random.Random
) -> list[int]:
    """The order in which this subject runs the blocks."""
    order = list(range(n_blocks))
    if scheme == "reverse" and counterbalance_index % 2 == 1:
        order.reverse()
    elif scheme == "latin":
        rows = williams_square(n_blocks)
        order = rows[counterbalance_index % len(rows)]
    elif scheme == "shuffle":
        rng.shuffle(order)
    return order


def iti_for(definition: DefinitionModel, rng: random.Random) -> float:
    timing = definition.timing
    return timing.iti_s + (rng.uniform(0.0, timing.iti_jitter_s) if timing.iti_jitter_s else 0.0)
