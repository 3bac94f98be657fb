"""A `limited` stretch goes with the trial it started in, counted once (experiments.clipping)."""

from __future__ import annotations

from typing import Any

import pytest

from server.experiments.clipping import GRACE_S, ClipLedger

S = 1_000_000_000  # ns


def limited(duration_s: float, ongoing: bool = False, side: str = "master") -> dict[str, Any]:
    values = {"duration_s": duration_s, "ongoing": 1.0 if ongoing else 0.0}
    return {"event": "limited", "side": side, "cause": "fade_out", "values": values}


def test_a_stretch_reported_after_the_next_trial_began_goes_with_its_own() -> None:
    ledger = ClipLedger()
    ledger.trial_started(1, 10 * S)
    ledger.trial_ended(14 * S)
    ledger.trial_started(2, 14 * S + S // 10)
    # clipped from 12.0 s to the withdraw at 14.0 s; reported 50 ms later, trial 2 is live
    clip = ledger.record(limited(2.0), 14 * S + S // 20 + S // 10, live_trial=2)
    assert (clip.trial_id, clip.stretches, clip.seconds) == (1, 1, 2.0)
    # one that began in trial 2 is trial 2's
    assert ledger.record(limited(0.3), 16 * S, live_trial=2).trial_id == 2


def test_an_ongoing_report_counts_at_once_and_its_end_adds_only_the_rest() -> None:
    ledger = ClipLedger()
    ledger.trial_started(1, 0)
    first = ledger.record(limited(0.5, ongoing=True), 3 * S, live_trial=1)
    assert (first.trial_id, first.stretches, first.seconds) == (1, 1, 0.5)
    ledger.trial_ended(4 * S)
    ledger.trial_started(2, 4 * S)
    end = ledger.record(limited(1.7), 4 * S + S // 5, live_trial=2)
    assert (end.trial_id, end.stretches) == (1, 0)
    assert end.seconds == pytest.approx(1.2)
    # sides are separate stretches
    other = ledger.record(limited(0.2, side="slave"), 5 * S, live_trial=2)
    assert (other.trial_id, other.stretches) == (2, 1)


def test_long_after_every_trial_it_is_the_sessions() -> None:
    ledger = ClipLedger()
    ledger.trial_started(1, 0)
    ledger.trial_ended(S)
    assert ledger.record(limited(0.1), S + round(GRACE_S * S) + S, live_trial=None).trial_id is None
    assert ledger.record(limited(0.1), S + S // 5, live_trial=None).trial_id == 1
