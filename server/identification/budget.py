"""What one check of the online identifier may spend: model evaluations, and the caller's deadline.

Why. A check's cost was unbounded (Levenberg-Marquardt up to 40 iterations of up to 9 evaluations
per fit, up to 21 fits to time the touch, the profile likelihood on top), and the answer is due at
a wall-clock deadline on a machine that may be loaded: CPU time becomes wall time at whatever
share of a core the worker gets. So every check runs under a `Budget`: a cap on forward-model
evaluations bounds its CPU whatever the posterior, and the caller's `expired` (the wall clock,
injected: nothing in this package reads a clock) stops it when the answer is due. The fit then
concludes with what it has computed (LM's current iterate is its best point so far), and the
event says so (`online.make_event`: `budget`, `decided_at_deadline`).

The unit. One evaluation is one call of `estimator.forward` over up to `PAIRS_PER_EVALUATION`
parameter pairs; a call over more pairs counts ceil(pairs / 64). Measured on a 2-core VM (about
108 model nodes, any loop rate): 0.2 ms for one pair, 1.5-2 ms for 63 pairs, 11-22 ms for 567,
so the cost of a check is within a small factor of its count times ~0.3 ms.

The clock is consulted only while `clock_armed`: the caller arms it once it has an answer to fall
back on (a previous check's estimate, or a fit of this check), so a deadline never leaves a
contact with nothing. Imports the standard library only.
"""

from __future__ import annotations

from collections.abc import Callable

#: Parameter pairs one evaluation covers (the profile's and the grid's batched calls are 48-63).
PAIRS_PER_EVALUATION = 64

#: Why a budget stopped the work: the evaluation cap, or the caller's deadline.
CUT_EVALUATIONS = "evaluations"
CUT_DEADLINE = "deadline"


class Budget:
    """A cap of `limit` evaluations and an optional deadline (`expired() -> True` when due).

    `allows(n)` says whether n more evaluations may start; when it says no, `cut` records why
    (the first reason; a deadline overrides an earlier cap). `spend(pairs)` counts a call.
    Not thread-safe: one check in one thread."""

    def __init__(self, limit: int, expired: Callable[[], bool] | None = None) -> None:
        if limit < 1:
            raise ValueError(f"a budget needs at least one evaluation, got {limit!r}")
        self.limit = int(limit)
        self.evaluations = 0
        self.cut: str | None = None
        self.clock_armed = True
        self._expired = expired

    def spend(self, pairs: int) -> None:
        """Count one forward-model call over `pairs` parameter pairs."""
        self.evaluations += max(1, -(-int(pairs) // PAIRS_PER_EVALUATION))

    @property
    def remaining(self) -> int:
        return self.limit - self.evaluations

    def allows(self, evaluations: int = 1) -> bool:
        """True when `evaluations` more fit within the cap and the deadline has not come."""
        if self.clock_armed and self._expired is not None and self._expired():
            self.cut = CUT_DEADLINE
            return False
        if self.evaluations + evaluations > self.limit:
            self.cut = self.cut or CUT_EVALUATIONS
            return False
        return True

    @property
    def deadline_cut(self) -> bool:
        return self.cut == CUT_DEADLINE


def unlimited() -> Budget:
    """A budget that never stops anything (offline fits: calibration, tests of the model)."""
    return Budget(1 << 62)
