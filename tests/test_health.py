"""Stuck runs and the late decline (mlmdp_marl.experiments.health) against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mlmdp_marl.experiments.health import (
    has_drought,
    late_rate_ratio,
    longest_drought,
    stuck_seeds,
)


def test_stuck_seeds_are_below_a_third_of_the_median() -> None:
    goals = {"a": 120, "b": 131, "c": 14, "d": 27, "e": 150, "f": 111, "g": 166}
    # median 120, line 40: c and d are stuck
    assert stuck_seeds(goals) == ["c", "d"]
    assert stuck_seeds({1: 0, 2: 0, 3: 0}) == []  # a median of 0 makes nothing stuck
    assert stuck_seeds({1: 39.9, 2: 120, 3: 130}) == [1]
    assert stuck_seeds({1: 40.0, 2: 120, 3: 130}) == []


@pytest.mark.parametrize("bad", [{}, {1: -1.0}, {1: math.nan}])
def test_stuck_seeds_refuses_bad_goals(bad) -> None:
    with pytest.raises(ValueError):
        stuck_seeds(bad)


def test_late_rate_ratio_by_hand() -> None:
    steps = np.arange(1000, 50_001, 1000)
    constant = steps * 0.01  # one goal per 100 steps throughout
    assert late_rate_ratio(steps, constant) == pytest.approx(1.0)
    # 0.01 per step until 40,000, then 0.005: late 50 goals / 10,000, early 100 / 10,000
    slowing = np.where(steps <= 40_000, steps * 0.01, 400 + (steps - 40_000) * 0.005)
    assert late_rate_ratio(steps, slowing) == pytest.approx(0.5)
    assert math.isnan(late_rate_ratio(steps, np.zeros(steps.size)))


@settings(max_examples=50, deadline=None)
@given(
    rates=st.lists(st.floats(0.0, 0.1), min_size=50, max_size=50),
    scale=st.floats(0.1, 10.0),
)
def test_late_rate_ratio_is_scale_free_and_matches_direct_rates(rates, scale) -> None:
    steps = np.arange(1000, 50_001, 1000)
    goals = np.cumsum(np.array(rates) * 1000)
    ratio = late_rate_ratio(steps, goals)
    early = goals[14] - goals[4]  # steps 5,000 .. 15,000
    late = goals[-1] - goals[39]  # steps 40,000 .. 50,000
    if early > 0:
        assert ratio == pytest.approx(late / early, rel=1e-9, abs=1e-12)
        assert late_rate_ratio(steps, goals * scale) == pytest.approx(ratio, rel=1e-9, abs=1e-12)
    else:
        assert math.isnan(ratio)


@pytest.mark.parametrize(
    "steps, goals, kwargs",
    [
        ([1000, 2000], [1, 2, 3], {}),
        ([2000, 1000], [1, 2], {}),
        ([1000, 2000], [2, 1], {}),
        ([1000, 20_000], [1, 2], {"early": (5000, 25_000)}),
        ([1000, 20_000], [1, 2], {"late": 30_000}),
    ],
)
def test_late_rate_ratio_refuses_bad_input(steps, goals, kwargs) -> None:
    with pytest.raises(ValueError):
        late_rate_ratio(steps, goals, **kwargs)


def test_the_longest_drought_counts_whole_intervals_after_the_first_goal():
    marks = [1000 * k for k in range(1, 11)]
    # no goal in the first two intervals (learning the map), then goals, a gap of 4 intervals
    goals = [0, 0, 5, 9, 9, 9, 9, 9, 14, 20]
    assert longest_drought(marks, goals) == 4000.0
    assert has_drought(marks, goals) is False  # 10 x 10,000 / 20 = 5,000 steps > 4,000
    assert has_drought(marks, goals, factor=8.0) is True  # 4,000 >= 8 x 500
    assert longest_drought(marks, [3] * 10) == 9000.0  # every goal in the first interval
    assert has_drought(marks, [3] * 10) is False  # 9,000 < 10 x 10,000 / 3
    assert has_drought(marks, [30] * 10) is True  # 9,000 >= 10 x 10,000 / 30
    assert longest_drought(marks, list(range(1, 11))) == 0.0
    assert longest_drought(marks, [0] * 10) == 10000.0 and has_drought(marks, [0] * 10)
    with pytest.raises(ValueError, match="not decrease"):
        longest_drought(marks, [1, 0, 2, 3, 4, 5, 6, 7, 8, 9])
    with pytest.raises(ValueError, match="one length"):
        has_drought(marks, [1, 2])


def test_a_steady_forager_has_no_drought_a_stalled_one_has():
    """Monte Carlo: Poisson goals at a steady rate (one per 500 steps) make a drought with
    probability about 100 e^-10 per run; the same runs with no goal over steps 20,000-30,000
    (20 times the mean gap) always have one."""
    rng = np.random.default_rng(5)
    marks = np.arange(1000, 50_001, 1000)
    flagged = 0
    for _ in range(200):
        arrivals = np.cumsum(rng.exponential(500.0, size=400))
        flagged += has_drought(marks, np.searchsorted(arrivals, marks, side="right"))
        kept = arrivals[(arrivals <= 20_000) | (arrivals > 30_000)]
        assert has_drought(marks, np.searchsorted(kept, marks, side="right"))
    assert flagged <= 5
