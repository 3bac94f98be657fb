"""The gap logs of a station's link (server/remote/gaps.py): the largest gap, the big ones."""

from __future__ import annotations

from server.remote.gaps import GapLog


def test_gaps_between_marks_are_logged_over_the_threshold_with_their_end() -> None:
    log = GapLog(0.1, keep=2)
    for t in (0.0, 0.005, 0.5, 0.505, 1.7, 1.705, 2.0):
        log.mark(t)
    assert log.max_s == 1.7 - 0.505
    assert log.count == 3  # 0.495, 1.195, 0.295
    assert [end for end, _ in log.recent] == [1.7, 2.0]  # the last `keep`
    log.add(3.0, 0.05)  # a measured lag under the threshold: only the maximum would move
    d = log.as_dict()
    assert d["over_threshold"] == 3 and d["threshold_s"] == 0.1 and len(d["recent"]) == 2
