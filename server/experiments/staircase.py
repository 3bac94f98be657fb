"""Transformed up-down staircases: PsychoPy `StairHandler` semantics, plus what its users asked for.

Rules (Levitt 1971; PsychoPy `psychopy/data/staircase.py`):
- n-up/m-down: the level goes up after `n_up` consecutive wrong answers and down after `n_down`
  consecutive right ones; 1-up/n-down converges on p = 0.5^(1/n) (1/2 -> 70.7 %, 1/3 -> 79.4 %).
- With `apply_initial_rule` the rule is 1-up/1-down until the first reversal (fast approach).
- A reversal is a change of direction; its intensity is that of the trial that caused it.
- The step size advances along `step_sizes` at each reversal (the step taken *at* the reversal
  already uses the new size, as in PsychoPy); past the list's end the last size is kept.
- 'lin' adds/subtracts the step; 'log' multiplies/divides by 10^step; 'db' by 10^(step/20).
  Levels are clipped to [min_val, max_val].

Differences, on purpose (REFERENCES §4):
- Stopping: `stop="any"` (default) ends at `n_reversals` reversals OR `n_trials` trials,
  whichever first (psychopy#1046); `stop="all"` is PsychoPy's (both). A criterion of None is no
  criterion; `max_trials` is a hard cap either way.
- Separate up and down steps (`step_sizes_up`, psychopy#1047), e.g. Kaernbach's weighted rule.
- `n_reversals` is never raised silently to len(step_sizes) (psychopy#1342).
- Every response carries the intensity it was given at (`add_response(correct, intensity)`), and
  an interleaved set hands each trial's answer to the staircase that issued it with that trial's
  intensity, so intensities can never misalign (psychopy#413); the step after a reversal is
  computed from the counters *after* the reversal is booked (psychopy#539).

Pure: no clock, no I/O; randomness only in `InterleavedStaircases`, from an injected RNG.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Literal

from server.experiments.errors import ExperimentError

StepType = Literal["lin", "log", "db"]


class StaircaseError(ExperimentError):
    """A staircase was used out of order (a response without a pending trial...)."""


@dataclass
class Staircase:
    start_val: float
    step_sizes: list[float] = field(default_factory=lambda: [4.0])
    n_up: int = 1
    n_down: int = 3
    step_type: StepType = "db"
    n_reversals: int | None = None
    n_trials: int | None = None
    stop: Literal["any", "all"] = "any"
    max_trials: int = 500
    apply_initial_rule: bool = True
    min_val: float | None = None
    max_val: float | None = None
    step_sizes_up: list[float] | None = None
    name: str = ""

    intensities: list[float] = field(default_factory=list, init=False)
    data: list[int] = field(default_factory=list, init=False)
    reversal_points: list[int] = field(default_factory=list, init=False)
    reversal_intensities: list[float] = field(default_factory=list, init=False)
    finished: bool = field(default=False, init=False)
    _direction: Literal["start", "up", "down"] = field(default="start", init=False)
    _counter: int = field(default=0, init=False)  # +k: k right in a row, -k: k wrong
    _next: float = field(default=0.0, init=False)
    _pending: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        if not self.step_sizes or any(s <= 0 for s in self.step_sizes):
            raise ValueError("step_sizes must be a non-empty list of positive numbers")
        if self.step_sizes_up is not None and (
            not self.step_sizes_up or any(s <= 0 for s in self.step_sizes_up)
        ):
            raise ValueError("step_sizes_up must be a non-empty list of positive numbers")
        if self.n_up < 1 or self.n_down < 1:
            raise ValueError("n_up and n_down must be >= 1")
        if self.step_type not in ("lin", "log", "db"):
            raise ValueError(f"step_type must be lin, log or db, not {self.step_type!r}")
        if self.step_type != "lin" and self.start_val <= 0:
            raise ValueError("log and db steps need a positive start value")
        if self.n_reversals is None and not self.n_trials:
            raise ValueError("give n_reversals, n_trials or both: otherwise it never stops")
        self._next = self._clip(float(self.start_val))

    # -- the handler's two calls ------------------------------------------------------------
    def next_intensity(self) -> float:
        """The level of the next trial (the staircase then waits for its response)."""
        if self.finished:
            raise StaircaseError(f"staircase {self.name!r} is finished")
        if self._pending:
            raise StaircaseError(f"staircase {self.name!r} is waiting for a response")
        self._pending = True
        self.intensities.append(self._next)
        return self._next

    def add_response(self, correct: bool | int, intensity: float | None = None) -> None:
        """Book the answer to the pending trial; `intensity` (if given) replaces its level."""
        if not self._pending:
            raise StaircaseError(f"staircase {self.name!r} has no trial waiting for a response")
        self._pending = False
        if intensity is not None:
            self.intensities[-1] = float(intensity)
        result = 1 if correct else 0
        run = bool(self.data) and self.data[-1] == result
        self.data.append(result)
        if result:
            self._counter = self._counter + 1 if run and self._counter > 0 else 1
        else:
            self._counter = self._counter - 1 if run and self._counter < 0 else -1
        self._update()

    def cancel_pending(self) -> None:
        """Forget the pending trial (skipped or aborted): the same level will be issued again."""
        if self._pending:
            self._pending = False
            self.intensities.pop()

    # -- internals ----------------------------------------------------------------------------
    def _update(self) -> None:
        initial = self.apply_initial_rule and not self.reversal_intensities
        move: Literal["up", "down"] | None
        if initial:
            move = "down" if self.data[-1] == 1 else "up"
        elif self._counter >= self.n_down:
            move = "down"
        elif self._counter <= -self.n_up:
            move = "up"
        else:
            move = None
        if move is not None:
            if self._direction not in ("start", move):
                self.reversal_points.append(len(self.data) - 1)
                self.reversal_intensities.append(self.intensities[-1])
            self._direction = move
            self._step(move)
        n_rev, n_tr = len(self.reversal_intensities), len(self.data)
        rev_done = self.n_reversals is not None and n_rev >= self.n_reversals
        trials_done = bool(self.n_trials) and n_tr >= (self.n_trials or 0)
        if self.stop == "any":
            done = rev_done or trials_done
        else:
            done = (rev_done or self.n_reversals is None) and (trials_done or not self.n_trials)
        self.finished = done or n_tr >= self.max_trials

    def _step_size(self, move: Literal["up", "down"]) -> float:
        sizes = self.step_sizes_up if (move == "up" and self.step_sizes_up) else self.step_sizes
        return sizes[min(len(self.reversal_intensities), len(sizes) - 1)]

    def _step(self, move: Literal["up", "down"]) -> None:
        size = self._step_size(move)
        sign = 1.0 if move == "up" else -1.0
        if self.step_type == "lin":
            value = self._next + sign * size
        else:  # a factor of 10^300 already leaves every range: no OverflowError mid-session
            exponent = sign * size if self.step_type == "log" else sign * size / 20.0
            value = self._next * 10.0 ** max(-300.0, min(300.0, exponent))
        self._next = self._clip(value)
        self._counter = 0

    def _clip(self, value: float) -> float:
        if self.min_val is not None:
            value = max(self.min_val, value)
        if self.max_val is not None:
            value = min(self.max_val, value)
        return value

    def threshold(self, n_last: int = 6) -> float:
        """Mean of the last `n_last` reversal intensities (geometric mean for log/db steps)."""
        revs = self.reversal_intensities[-n_last:] if n_last > 0 else self.reversal_intensities
        if not revs:
            return math.nan
        if self.step_type == "lin":
            return sum(revs) / len(revs)
        return 10.0 ** (sum(math.log10(r) for r in revs) / len(revs))


@dataclass
class InterleavedStaircases:
    """Several staircases run in random alternation; each trial belongs to one of them.

    `next()` picks, with the injected RNG, among staircases that are unfinished and have no
    trial outstanding; `respond(name, correct, intensity)` books the answer on that staircase.
    """

    staircases: list[Staircase]
    rng: random.Random

    def __post_init__(self) -> None:
        names = [s.name for s in self.staircases]
        if len(set(names)) != len(names) or not all(names):
            raise ValueError(f"interleaved staircases need unique non-empty names, got {names}")

    @property
    def finished(self) -> bool:
        return all(s.finished for s in self.staircases)

    def by_name(self, name: str) -> Staircase:
        for stair in self.staircases:
            if stair.name == name:
                return stair
        raise StaircaseError(f"no staircase named {name!r}")

    def next(self) -> tuple[str, float] | None:
        """(staircase name, intensity) of the next trial, or None when none is ready."""
        ready = [s for s in self.staircases if not s.finished and not s._pending]
        if not ready:
            return None
        stair = self.rng.choice(ready)
        return stair.name, stair.next_intensity()

    def respond(self, name: str, correct: bool, intensity: float) -> None:
        self.by_name(name).add_response(correct, intensity)
