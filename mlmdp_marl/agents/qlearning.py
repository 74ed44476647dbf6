"""Tabular Q-learning foragers with Boltzmann selection: the paper's Fig. 4 baselines.

Update (Watkins), with ``s' = observation_next``:

    Q(s, a) <- Q(s, a) + learning_rate * (r + discount * max_a' Q(s', a') - Q(s, a))

(``discount * max`` is dropped when ``terminated``; the grid environments never terminate).
Selection: ``pi(a | s) = exp(Q(s, a) / temperature) / sum_b exp(Q(s, b) / temperature)``,
computed as ``exp((Q(s, a) - max_b Q(s, b)) / temperature)`` so it never overflows.

``exploration="count"`` adds an exploration bonus on state counts (MBIE-EB, Strehl & Littman
2008, J. Comput. Syst. Sci. 74:1309, applied to states):

    r+ = r + count_bonus / sqrt(n(s'))

where ``n(s')`` counts arrivals in ``s'`` including this one (so the first arrival earns the
whole ``count_bonus``). The same Boltzmann selection acts on the bonus-trained Q.

Both start optimistic: ``Q_0 = r_max / (1 - discount)`` with ``r_max = 1`` (20 at our first design's
``discount = 0.95``), unless ``initial_value`` is given.

Hot path: Q lives in a list of lists of floats and uniforms are drawn from the generator in
blocks of 4,096, because for five actions pure Python beats numpy calls on tiny arrays by more
than ten times (measured: about 1.4 us per ``act`` and 0.8 us per ``observe``).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from mlmdp_marl.agents.base import (
    as_generator,
    check_action,
    check_agent_id,
    check_state,
    positive_int,
)

__all__ = ["EXPLORATIONS", "QLearningForager", "boltzmann_probabilities"]

EXPLORATIONS = ("boltzmann", "count")
_BLOCK = 4096  # uniforms drawn per call to the generator


def boltzmann_probabilities(action_values: Any, temperature: float) -> np.ndarray:
    """pi(a) = exp(Q(a) / temperature) / sum_b exp(Q(b) / temperature), computed stably.

    Args:
        action_values: array of shape (n_actions,), the Q values of one state.
        temperature: tau > 0.

    Returns:
        array of shape (n_actions,), float64, summing to 1.
    """
    temperature = _positive_float("temperature", temperature)
    values = np.asarray(action_values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(
            f"action_values must be a non-empty finite 1-D array; got shape {values.shape}"
        )
    weights = np.exp((values - values.max()) / temperature)
    return weights / weights.sum()


class QLearningForager:
    """Optimistic tabular Q-learning with Boltzmann selection, with or without a count bonus.

    Args:
        agent_id: the forager's name, e.g. ``"forager_0"``.
        n_states: number of states; observations must be ints in ``0 .. n_states - 1``.
        n_actions: number of actions (5 in every grid environment).
        exploration: ``"boltzmann"`` (Q-learning on the reward) or ``"count"`` (reward plus
            ``count_bonus / sqrt(n(s'))``).
        learning_rate: step size in (0, 1].
        discount: gamma in [0, 1).
        temperature: tau > 0 of the Boltzmann selection.
        count_bonus: beta >= 0 (used only by ``"count"``).
        initial_value: Q_0 for every entry; default ``1 / (1 - discount)`` (optimistic).
        rng: a ``np.random.Generator`` (used as is), an int seed, or None (fresh entropy).

    Attributes:
        q_values: array of shape (n_states, n_actions), a copy of Q.
        state_counts: array of shape (n_states,), arrivals per state (``"count"`` only
            increments it).

    Raises:
        TypeError, ValueError: a bad argument, named with what was expected.
    """

    def __init__(
        self,
        agent_id: str,
        n_states: int,
        n_actions: int = 5,
        *,
        exploration: str = "boltzmann",
        learning_rate: float = 0.1,
        discount: float = 0.95,
        temperature: float = 0.1,
        count_bonus: float = 0.1,
        initial_value: float | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self.agent_id = check_agent_id(agent_id)
        self.n_states = positive_int("n_states", n_states)
        self.n_actions = positive_int("n_actions", n_actions)
        if exploration not in EXPLORATIONS:
            raise ValueError(f"exploration must be one of {EXPLORATIONS}; got {exploration!r}")
        self.exploration = exploration
        self.learning_rate = _real_in("learning_rate", learning_rate, 0.0, 1.0, low_open=True)
        self.discount = _real_in("discount", discount, 0.0, 1.0, high_open=True)
        self.temperature = _positive_float("temperature", temperature)
        self.count_bonus = _real_in("count_bonus", count_bonus, 0.0, math.inf)
        if initial_value is None:
            initial_value = 1.0 / (1.0 - self.discount)
        self.initial_value = _real_in("initial_value", initial_value, -math.inf, math.inf)
        self._rng = as_generator(rng)
        self._q = [[self.initial_value] * self.n_actions for _ in range(self.n_states)]
        self._counts = [0] * self.n_states
        self._uniforms: list[float] = []
        self._inverse_temperature = 1.0 / self.temperature
        self._use_bonus = exploration == "count"

    # ------------------------------------------------------------------ the contract
    def act(self, observation: Any, view: Any = None) -> int:
        """Draw an action from the Boltzmann policy of ``observation`` (``view`` ignored)."""
        row = self._q[check_state(observation, "observation", self.n_states)]
        top = max(row)
        scale = self._inverse_temperature
        exp = math.exp
        weights = [exp((value - top) * scale) for value in row]
        if not self._uniforms:
            self._uniforms = self._rng.random(_BLOCK).tolist()
        threshold = self._uniforms.pop() * sum(weights)
        cumulative = 0.0
        for action, weight in enumerate(weights):
            cumulative += weight
            if threshold < cumulative:
                return action
        return row.index(top)  # only reached through rounding at the top end

    def observe(
        self,
        observation: Any,
        action: int,
        reward: float,
        observation_next: Any,
        view: Any = None,
        *,
        terminated: bool = False,
    ) -> None:
        """One Q-learning update from ``(s, a, r, s')``; returns None (nothing to share)."""
        n_states = self.n_states
        state = check_state(observation, "observation", n_states)
        state_next = check_state(observation_next, "observation_next", n_states)
        action = check_action(action, self.n_actions)
        if type(reward) is not float:
            reward = _finite_reward(reward)
        elif not -math.inf < reward < math.inf:
            raise ValueError(f"reward must be a finite real number; got {reward!r}")
        if self._use_bonus:
            count = self._counts[state_next] + 1
            self._counts[state_next] = count
            reward += self.count_bonus / math.sqrt(count)
        target = reward if terminated else reward + self.discount * max(self._q[state_next])
        row = self._q[state]
        row[action] += self.learning_rate * (target - row[action])
        return None

    # -------------------------------------------------------------------- inspection
    def policy(self, observation: Any) -> np.ndarray:
        """Array of shape (n_actions,): the Boltzmann probabilities ``act`` samples from."""
        state = check_state(observation, "observation", self.n_states)
        return boltzmann_probabilities(self._q[state], self.temperature)

    @property
    def q_values(self) -> np.ndarray:
        """Array of shape (n_states, n_actions), float64: a copy of Q."""
        return np.array(self._q, dtype=np.float64)

    @property
    def state_counts(self) -> np.ndarray:
        """Array of shape (n_states,), int64: arrivals per state (count exploration only)."""
        return np.array(self._counts, dtype=np.int64)

    def __repr__(self) -> str:
        bonus = f", count_bonus={self.count_bonus}" if self._use_bonus else ""
        return (
            f"QLearningForager({self.agent_id!r}, n_states={self.n_states}, "
            f"exploration={self.exploration!r}, learning_rate={self.learning_rate}, "
            f"discount={self.discount}, temperature={self.temperature}{bonus})"
        )


def _finite_reward(reward: object) -> float:
    if isinstance(reward, (bool, np.bool_)) or not isinstance(reward, numbers.Real):
        raise ValueError(f"reward must be a finite real number; got {reward!r}")
    value = float(reward)
    if not math.isfinite(value):
        raise ValueError(f"reward must be a finite real number; got {reward!r}")
    return value


def _positive_float(name: str, value: object) -> float:
    return _real_in(name, value, 0.0, math.inf, low_open=True)


def _real_in(
    name: str,
    value: object,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """``value`` as a finite float in the interval, else TypeError/ValueError naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number; got {type(value).__name__}")
    number = float(value)
    too_low = number <= low if low_open else number < low
    too_high = number >= high if high_open else number > high
    if not math.isfinite(number) or too_low or too_high:
        interval = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be finite and in {interval}; got {value!r}")
    return number
