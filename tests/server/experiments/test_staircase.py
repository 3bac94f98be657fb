"""Staircases against hand-worked sequences and Levitt's (1971) convergence points."""

from __future__ import annotations

import math
import random

import pytest

from server.experiments.staircase import InterleavedStaircases, Staircase, StaircaseError


def run(stair: Staircase, answers: list[int]) -> list[float]:
    levels = []
    for a in answers:
        levels.append(stair.next_intensity())
        stair.add_response(a)
    return levels


def test_hand_worked_one_up_two_down() -> None:
    # Levitt's rules by hand: 1-up/1-down until the first reversal, then 1-up/2-down; the step
    # size moves to the next entry at each reversal (the reversal's own step uses it).
    stair = Staircase(10.0, step_sizes=[2.0, 1.0], n_up=1, n_down=2, step_type="lin", n_reversals=3)
    levels = run(stair, [1, 1, 0, 1, 1, 0])
    assert levels == [10, 8, 6, 7, 7, 6]
    assert stair.reversal_intensities == [6, 7, 6]
    assert stair.reversal_points == [2, 4, 5]
    assert stair.finished


def test_without_initial_rule_the_rule_applies_from_the_start() -> None:
    stair = Staircase(
        10.0, step_sizes=[1.0], n_down=2, step_type="lin", n_trials=5, apply_initial_rule=False
    )
    assert run(stair, [1, 1, 1, 0, 1]) == [10, 10, 9, 9, 10]


def test_db_and_log_steps_multiply() -> None:
    stair = Staircase(1.0, step_sizes=[20.0], n_down=1, step_type="db", n_trials=3)
    run(stair, [1])
    assert stair.next_intensity() == pytest.approx(0.1)  # -20 dB = /10
    stair = Staircase(1.0, step_sizes=[0.5], n_down=1, step_type="log", n_trials=3)
    run(stair, [0])
    assert stair.next_intensity() == pytest.approx(10**0.5)


def test_clipping_and_separate_up_steps() -> None:
    stair = Staircase(
        2.0,
        step_sizes=[1.0],
        step_sizes_up=[3.0],
        n_down=1,
        step_type="lin",
        n_trials=10,
        min_val=1.5,
        max_val=6.0,
    )
    assert run(stair, [1, 0, 0]) == [2.0, 1.5, 4.5]
    assert stair.next_intensity() == 6.0


def test_stop_any_vs_all_and_no_silent_raise() -> None:
    # psychopy#1342: two reversals asked for with three step sizes stay two.
    any_ = Staircase(
        5.0, step_sizes=[1, 0.5, 0.25], n_down=1, step_type="lin", n_reversals=2, n_trials=100
    )
    run(any_, [1, 0, 1])
    assert any_.n_reversals == 2 and any_.finished and len(any_.data) == 3
    all_ = Staircase(
        5.0, step_sizes=[1.0], n_down=1, step_type="lin", n_reversals=2, n_trials=6, stop="all"
    )
    run(all_, [1, 0, 1])
    assert not all_.finished
    run(all_, [0, 1, 0])
    assert all_.finished
    with pytest.raises(StaircaseError):
        all_.next_intensity()


def test_misuse_is_an_error() -> None:
    stair = Staircase(5.0, n_trials=3, step_type="lin")
    with pytest.raises(StaircaseError):
        stair.add_response(1)
    stair.next_intensity()
    with pytest.raises(StaircaseError):
        stair.next_intensity()
    stair.cancel_pending()
    assert stair.intensities == []
    with pytest.raises(ValueError):
        Staircase(5.0, step_type="lin")  # never stops


def logistic(x: float, mu: float = 0.0, s: float = 1.0) -> float:
    return 1.0 / (1.0 + math.exp(-(x - mu) / s))


@pytest.mark.parametrize(("n_down", "p_target"), [(1, 0.5), (2, 0.5**0.5), (3, 0.5 ** (1 / 3))])
def test_levitt_convergence_with_simulated_observer(n_down: int, p_target: float) -> None:
    """1-up/n-down converges where p(correct) = 0.5^(1/n) (Levitt 1971): 50, 70.7, 79.4 %."""
    rng = random.Random(1971)
    x_target = math.log(p_target / (1 - p_target))  # inverse logistic, mu 0, s 1
    estimates = []
    for _ in range(300):
        stair = Staircase(
            3.0, step_sizes=[1.0, 0.5, 0.25], n_up=1, n_down=n_down, step_type="lin", n_reversals=40
        )
        while not stair.finished:
            x = stair.next_intensity()
            stair.add_response(rng.random() < logistic(x))
        estimates.append(stair.threshold(30))
    mean = sum(estimates) / len(estimates)
    assert mean == pytest.approx(x_target, abs=0.08)


def test_interleaved_answers_go_to_their_own_staircase() -> None:
    """psychopy#413: each answer is booked on the staircase that issued the trial, at its level."""
    a = Staircase(10.0, step_sizes=[1.0], n_down=1, step_type="lin", n_trials=20, name="a")
    b = Staircase(50.0, step_sizes=[5.0], n_down=1, step_type="lin", n_trials=20, name="b")
    inter = InterleavedStaircases([a, b], random.Random(3))
    seen = {"a": [], "b": []}  # type: dict[str, list[float]]
    while not inter.finished:
        name, level = inter.next()  # type: ignore[misc]
        seen[name].append(level)
        inter.respond(name, True, level)  # always right: each goes down by its own step
    assert a.intensities == seen["a"] == [10.0 - i for i in range(20)]
    assert b.intensities == seen["b"] == [50.0 - 5 * i for i in range(20)]
    with pytest.raises(ValueError):
        InterleavedStaircases([a, Staircase(1.0, n_trials=1, name="a")], random.Random(0))
