"""Loss, duplicates and reordering from sequence numbers; RFC 3550 jitter."""

from __future__ import annotations

import pytest

from server.remote.quality import LinkQuality


def test_gaps_late_arrivals_and_duplicates() -> None:
    q = LinkQuality()
    for seq in (1, 2, 3, 5, 6, 10):  # 4, 7, 8, 9 missing
        assert q.seen(seq)
    assert q.lost == 4 and q.expected == 10
    assert not q.seen(4)  # late: reordered, no longer lost
    assert q.reordered == 1 and q.lost == 3
    assert not q.seen(5)  # again: a duplicate
    assert q.duplicates == 1 and q.lost == 3
    assert q.loss_fraction == pytest.approx(0.3)


def test_jitter_of_a_constant_delay_is_zero_and_grows_with_variation() -> None:
    q = LinkQuality()
    for k in range(50):
        q.transit(arrival_s=k * 0.005 + 0.2, sent_s=k * 0.005 + 7.0, offset_s=7.0 - 0.0)
    assert q.jitter_s == pytest.approx(0.0, abs=1e-12)
    assert q.delay_s == pytest.approx(0.2)
    for k in range(50, 100):
        q.transit(arrival_s=k * 0.005 + 0.2 + (0.01 if k % 2 else 0.0), sent_s=k * 0.005 + 7.0,
                  offset_s=7.0)  # fmt: skip
    assert q.jitter_s == pytest.approx(0.01, rel=0.05)  # RFC 3550: converges to mean |D|
