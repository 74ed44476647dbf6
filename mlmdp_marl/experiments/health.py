"""Two failures of a forager's run that a table can count: stuck runs and a late decline.

Both read only what every Fig. 4-style run records, its cumulative goals at checkpoints, so
they apply to any results directory (``results.csv``) after the fact.

- **Stuck**: a run whose goals are below a third of the median of its condition's runs on the
  same layout (:func:`stuck_seeds`). On long corridors the lone hierarchical forager is
  bimodal, stuck or not (docs/RESULTS.md): a stuck run collects a few goals where the others
  collect a hundred, so a third of the median separates the two modes with a wide margin.
- **Late decline**: the goal rate over the last ``late`` steps of a run against its rate over
  steps ``early[0] .. early[1]`` (:func:`late_rate_ratio`); a ratio below 0.95 is a decline
  (issue 14's criterion: the rate over the last 10,000 of 50,000 steps against steps
  5,000-15,000).
- **Drought**: a stretch without a goal, after the run's first goal, of at least
  :data:`DROUGHT_FACTOR` times the run's own mean steps per goal (:func:`has_drought`). A
  forager collecting goals at a steady rate r goes 10 / r steps without one with probability
  about e^-10 per gap (Poisson arrivals), so a drought is a failure, not bad luck; it catches
  the 10,000-22,000-step stretches of the irregular world that the stuck test misses (those
  runs still collect half the median).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = [
    "DECLINE_RATIO",
    "DROUGHT_FACTOR",
    "STUCK_FRACTION",
    "has_drought",
    "late_rate_ratio",
    "longest_drought",
    "stuck_seeds",
]

STUCK_FRACTION = 1.0 / 3.0
"""A run is stuck below this fraction of its condition's median goals."""
DECLINE_RATIO = 0.95
"""A late goal rate below this fraction of the early rate is a decline."""
DROUGHT_FACTOR = 10.0
"""A stretch without a goal of this many times the run's mean steps per goal is a drought."""


def stuck_seeds(final_goals: Mapping[object, float]) -> list:
    """The seeds whose goals are below :data:`STUCK_FRACTION` x the median over all seeds.

    Args:
        final_goals: seed -> goals at the end of the run, for one condition on one layout
            (at least one seed).

    Returns:
        the stuck seeds, in the mapping's order (none when the median is 0).

    Raises:
        ValueError: no seeds, or a goal count that is negative or not finite.
    """
    if not final_goals:
        raise ValueError("stuck_seeds needs the goals of at least one seed; got none")
    values = np.array([float(v) for v in final_goals.values()])
    if not np.isfinite(values).all() or (values < 0).any():
        raise ValueError(f"goals must be finite and >= 0; got {sorted(values.tolist())}")
    line = STUCK_FRACTION * float(np.median(values))
    return [seed for seed, goals in final_goals.items() if float(goals) < line]


def late_rate_ratio(
    checkpoints: Sequence[int],
    cumulative_goals: Sequence[float],
    *,
    early: tuple[int, int] = (5_000, 15_000),
    late: int = 10_000,
) -> float:
    """Goals per step over the last ``late`` steps over goals per step in ``early``.

    The cumulative goals are read at checkpoints (linear interpolation between them, 0 at step
    0), so windows need not fall on checkpoints. NaN when the early window has no goal.

    Args:
        checkpoints: increasing steps (> 0); the last is the run's length.
        cumulative_goals: goals collected by each checkpoint (non-decreasing).
        early: (start, stop) of the early window; late: length of the last window.

    Raises:
        ValueError: mismatched or unordered inputs, or windows outside the run.
    """
    steps, goals = _checked_goals(checkpoints, cumulative_goals)
    end = float(steps[-1])
    start, stop = early
    if not 0 <= start < stop <= end or not 0 < late <= end:
        raise ValueError(
            f"windows must lie in the run of {end:.0f} steps; got early={early}, late={late}"
        )
    at = np.concatenate([[0.0], steps]), np.concatenate([[0.0], goals])

    def collected(step: float) -> float:
        return float(np.interp(step, *at))

    early_rate = (collected(stop) - collected(start)) / (stop - start)
    late_rate = (collected(end) - collected(end - late)) / late
    return late_rate / early_rate if early_rate > 0 else float("nan")


def _checked_goals(checkpoints: Sequence[int], cumulative_goals: Sequence[float]):
    """(steps, goals) as float arrays, or a ValueError saying what was expected."""
    steps = np.asarray(checkpoints, dtype=float)
    goals = np.asarray(cumulative_goals, dtype=float)
    if steps.ndim != 1 or steps.shape != goals.shape or steps.size == 0:
        raise ValueError(
            f"checkpoints and cumulative_goals must be 1-D of one length; got shapes "
            f"{steps.shape} and {goals.shape}"
        )
    if (np.diff(steps) <= 0).any() or steps[0] <= 0:
        raise ValueError("checkpoints must be positive and increasing")
    if (np.diff(goals) < 0).any() or goals[0] < 0:
        raise ValueError("cumulative_goals must be >= 0 and not decrease")
    return steps, goals


def longest_drought(checkpoints: Sequence[int], cumulative_goals: Sequence[float]) -> float:
    """The longest stretch of whole checkpoint intervals without a goal after the interval of
    the run's first goal, in steps (0 if none; the whole run if it has no goal). Read at
    checkpoints, so a lower bound on the true gap, short by less than two intervals.

    Raises:
        ValueError: mismatched or unordered inputs.
    """
    steps, goals = _checked_goals(checkpoints, cumulative_goals)
    if goals[-1] == 0:
        return float(steps[-1])
    edges = np.concatenate([[0.0], steps])
    collected = np.diff(np.concatenate([[0.0], goals]))  # goals in each interval
    first = int(np.flatnonzero(collected > 0)[0])
    longest = run = 0.0
    for interval in range(first + 1, collected.size):
        run = run + (edges[interval + 1] - edges[interval]) if collected[interval] == 0 else 0.0
        longest = max(longest, run)
    return float(longest)


def has_drought(
    checkpoints: Sequence[int], cumulative_goals: Sequence[float], factor: float = DROUGHT_FACTOR
) -> bool:
    """True if :func:`longest_drought` is at least ``factor`` x the run's mean steps per goal
    (its length over its goals; a run without a goal is one drought)."""
    steps, goals = _checked_goals(checkpoints, cumulative_goals)
    if goals[-1] == 0:
        return True
    return longest_drought(steps, goals) >= factor * float(steps[-1]) / float(goals[-1])
