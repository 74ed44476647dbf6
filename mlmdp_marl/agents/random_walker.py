"""The passive forager: uniform over the five actions (Fig. 4's random walk).

With moves into walls counted as "stay", uniform actions are the passive dynamics of the
grid environments up to the extra weight on "stay" next to walls (a cell with ``d`` valid
moves stays with probability ``(5 - d) / 5``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mlmdp_marl.agents.base import (
    as_generator,
    check_action,
    check_agent_id,
    check_state,
    positive_int,
)

__all__ = ["RandomWalker"]

_BLOCK = 4096  # actions drawn per call to the generator


class RandomWalker:
    """Picks one of ``n_actions`` uniformly at every step and learns nothing.

    Args:
        agent_id: the forager's name, e.g. ``"forager_0"``.
        n_states: number of states; observations must be ints in ``0 .. n_states - 1``.
        n_actions: number of actions (5 in every grid environment).
        rng: a ``np.random.Generator`` (used as is), an int seed, or None (fresh entropy).

    Actions are drawn in blocks of 4,096 from ``rng``, so the action sequence depends only on
    the seed.
    """

    def __init__(
        self,
        agent_id: str,
        n_states: int,
        n_actions: int = 5,
        *,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self.agent_id = check_agent_id(agent_id)
        self.n_states = positive_int("n_states", n_states)
        self.n_actions = positive_int("n_actions", n_actions)
        self._rng = as_generator(rng)
        self._actions: list[int] = []

    def act(self, observation: Any, view: Any = None) -> int:
        """A uniform action in ``0 .. n_actions - 1`` (``view`` is ignored)."""
        check_state(observation, "observation", self.n_states)
        if not self._actions:
            block = self._rng.integers(self.n_actions, size=_BLOCK)
            self._actions = block[::-1].tolist()
        return self._actions.pop()

    def observe(
        self,
        observation: Any,
        action: int,
        reward: float,
        observation_next: Any,
        view: Any = None,
    ) -> None:
        """Nothing to learn; checks the transition and returns None."""
        check_state(observation, "observation", self.n_states)
        check_state(observation_next, "observation_next", self.n_states)
        check_action(action, self.n_actions)

    def __repr__(self) -> str:
        return f"RandomWalker({self.agent_id!r}, n_states={self.n_states})"
