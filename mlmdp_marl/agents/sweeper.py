"""A forager that knows the map and searches it systematically: every result's upper anchor.

The task it is built for (``envs`` foraging): a hidden goal room, ``k = floor(f * n)`` of its
``n`` cells rewarded (``f = reward_fraction``, 1/2 by default); the first rewarded cell entered
pays +1 and the next goal room is drawn uniformly among the *other* rooms. The sweeper knows
the layout and these rules, but not the goal room; it learns only from its own rewards.

## Belief
Since its last goal the sweeper keeps the set of cells it has *checked* (entered by a step;
the cell it stands on after a reset or after a goal is unchecked), ``m_r`` of them in room
``r``. Room ``r``'s weight is ``prior_r * miss_r(m_r)``, where ``prior_r`` is 1, except 0 for
the room of the last goal and for rooms too small to hold a rewarded cell (``k_r = 0``), and

    miss_r(m) = C(n_r - m, k_r) / C(n_r, k_r)

is the probability that ``m`` checked cells of the goal room all missed its rewards. The
weights are the unnormalised posterior over the goal room. Checking one more cell of ``r``
after ``m`` gains ``prior_r * (miss_r(m) - miss_r(m + 1))`` (detection mass); doors gain 0.

## Rule (recomputed whenever the current plan is finished)
1. Breadth-first search from the current cell over the move graph gives the shortest distance
   ``d(c)`` to every cell; among the shortest paths to ``c`` it keeps the one of largest
   *path gain*: the summed detection mass of the unchecked cells it enters, counted exactly
   per room (the ``j``-th new cell of room ``r`` on the path gains
   ``prior_r * (miss_r(m_r + j - 1) - miss_r(m_r + j))``).
2. The target is the cell of largest rate ``path gain / d(c)``; staying put is the candidate
   ``gain of the current cell / 1`` when that cell is unchecked. Ties (relative 1e-12) are
   broken uniformly with the forager's generator. The search stops expanding at distance ``d``
   once ``total remaining mass / d`` cannot beat the best rate found (an exact bound).
3. The sweeper walks the path to the target, then plans again. A reward clears the checked
   set and the plan and sets the prior of the room it was found in to 0. If no mass is left
   (possible only if the rules differ from the ones assumed, e.g. another forager took a
   shared goal: with ``goal_mode="shared"`` the sweeper sees only its own rewards), the
   checked set is cleared and the priors return to their initial values: a new round.

On the corridor of rooms this is a door-row sweeper, made adaptive: crossing a room on the
door row checks its 5 middle cells (a goal room is then missed with probability
C(13, 5) / C(25, 5) = 2.4%), so the rate rule walks the door row towards one end and back,
leaves each room as soon as the rest of the map offers more detection per step, and returns
to a room it crossed without finding the goal only when the other rooms are spent. On any
layout with rooms (2D grids of rooms, text maps) the same rule is a greedy detection-rate
search (Blackwell's ratio rule with travel costs). It measured 9% above the literal
sweeper on 20 rooms, 605 against 557 goals in 50,000 steps (docs/RESULTS_baselines.md).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from mlmdp_marl.agents.base import (
    as_generator,
    check_action,
    check_agent_id,
    check_state,
)

__all__ = ["SweeperForager"]

_TIE = 1e-12


class SweeperForager:
    """The map-knowing search forager (the rule is in the module docstring).

    Args:
        agent_id: the forager's name, e.g. ``"forager_0"``.
        layout: the map, an ``envs.GridLayout`` (any object with ``n_states``, ``n_rooms``,
            ``move_table`` of shape (n_states, n_actions) and ``room_labels`` of shape
            (n_states,), -1 for doors).
        reward_fraction: the share ``f`` of a goal room's cells that is rewarded, in (0, 1].
        rng: a ``np.random.Generator`` (used as is), an int seed, or None (fresh entropy);
            used only to break ties.

    Attributes:
        checked_states: array of shape (n_states,), bool: cells checked since the last goal.
        room_weights: array of shape (n_rooms,): the unnormalised posterior over the goal room.
        n_plans: how many times a path has been planned.
    """

    def __init__(
        self,
        agent_id: str,
        layout: Any,
        *,
        reward_fraction: float = 0.5,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self.agent_id = check_agent_id(agent_id)
        for attribute in ("n_states", "n_rooms", "move_table", "room_labels"):
            if not hasattr(layout, attribute):
                raise TypeError(
                    f"layout must be a GridLayout (with n_states, n_rooms, move_table, "
                    f"room_labels); got {type(layout).__name__} without {attribute!r}"
                )
        if (
            isinstance(reward_fraction, bool)
            or not isinstance(reward_fraction, (int, float, np.integer, np.floating))
            or not 0.0 < reward_fraction <= 1.0
        ):
            raise ValueError(f"reward_fraction must be in (0, 1]; got {reward_fraction!r}")
        self.layout = layout
        self.reward_fraction = float(reward_fraction)
        self.n_states = int(layout.n_states)
        self.n_rooms = int(layout.n_rooms)
        if self.n_rooms < 1:
            raise ValueError("layout has no room; the sweeper searches rooms for goals")
        move_table = np.asarray(layout.move_table)
        room_labels = np.asarray(layout.room_labels)
        if move_table.ndim != 2 or move_table.shape[0] != self.n_states:
            raise ValueError(
                f"layout.move_table must have shape (n_states={self.n_states}, n_actions); "
                f"got {move_table.shape}"
            )
        self.n_actions = int(move_table.shape[1])
        self._rng = as_generator(rng)
        self._room_of: list[int] = room_labels.tolist()
        # For each state, the distinct other states one move away, with the action that gets there.
        self._moves: list[list[tuple[int, int]]] = []
        for state, row in enumerate(move_table.tolist()):
            seen = {state}
            moves = []
            for action, target in enumerate(row):
                if target not in seen:
                    seen.add(target)
                    moves.append((target, action))
            self._moves.append(moves)
        sizes = np.bincount(room_labels[room_labels >= 0], minlength=self.n_rooms).tolist()
        self._miss: list[list[float]] = []
        # Rooms too small to hold a rewarded cell can never be a goal room: prior 0.
        self._base_prior = [1.0 if math.floor(self.reward_fraction * n) > 0 else 0.0 for n in sizes]
        if not any(self._base_prior):
            raise ValueError(
                f"reward_fraction={reward_fraction!r} leaves no rewarded cell in any room "
                f"(room sizes {sizes}); no room can be a goal room"
            )
        for size in sizes:
            rewarded = math.floor(self.reward_fraction * size)
            # miss[m] = C(n - m, k) / C(n, k), by the product (n - k - i) / (n - i).
            miss = [1.0]
            for i in range(size):
                miss.append(miss[-1] * max(size - rewarded - i, 0) / (size - i))
            self._miss.append(miss)
        self.n_plans = 0
        self._checked: list[bool] = []
        self._n_checked: list[int] = []
        self._prior: list[float] = []
        self._plan_actions: list[int] = []
        self._plan_states: list[int] = []
        self.reset()

    # ------------------------------------------------------------------ the contract
    def act(self, observation: Any, view: Any = None) -> int:
        """The next action of the plan from ``observation``, planning first if needed."""
        state = check_state(observation, "observation", self.n_states)
        if not self._plan_states or self._plan_states[-1] != state:
            self._plan(state)
        self._plan_states.pop()
        return self._plan_actions.pop()

    def observe(
        self,
        observation: Any,
        action: int,
        reward: float,
        observation_next: Any,
        view: Any = None,
    ) -> None:
        """Mark ``observation_next`` checked; on a reward, start a new search. Returns None."""
        check_state(observation, "observation", self.n_states)
        state_next = check_state(observation_next, "observation_next", self.n_states)
        check_action(action, self.n_actions)
        if isinstance(reward, (bool, np.bool_)) or not isinstance(
            reward, (int, float, np.integer, np.floating)
        ):
            raise ValueError(f"reward must be a finite real number; got {reward!r}")
        if not math.isfinite(reward):
            raise ValueError(f"reward must be a finite real number; got {reward!r}")
        if reward > 0:
            self._new_round(found_in=self._room_of[state_next])
            return None
        if not self._checked[state_next]:
            self._checked[state_next] = True
            room = self._room_of[state_next]
            if room >= 0:
                self._n_checked[room] += 1
        return None

    def reset(self) -> None:
        """Forget the search (for a new episode of the same layout); keeps the generator."""
        self._checked = [False] * self.n_states
        self._n_checked = [0] * self.n_rooms
        self._prior = list(self._base_prior)
        self._plan_actions = []
        self._plan_states = []

    # -------------------------------------------------------------------- inspection
    @property
    def checked_states(self) -> np.ndarray:
        """Array of shape (n_states,), bool: the cells checked since the last goal."""
        return np.array(self._checked, dtype=bool)

    @property
    def room_weights(self) -> np.ndarray:
        """Array of shape (n_rooms,): ``prior_r * miss_r(m_r)``, the unnormalised posterior."""
        return np.array(
            [
                p * miss[m]
                for p, miss, m in zip(self._prior, self._miss, self._n_checked, strict=True)
            ]
        )

    def __repr__(self) -> str:
        return (
            f"SweeperForager({self.agent_id!r}, n_states={self.n_states}, "
            f"n_rooms={self.n_rooms}, reward_fraction={self.reward_fraction})"
        )

    # ---------------------------------------------------------------------- planning
    def _new_round(self, found_in: int) -> None:
        self.reset()
        if found_in >= 0 and sum(self._prior) > self._prior[found_in]:
            self._prior[found_in] = 0.0

    def _plan(self, start: int) -> None:
        """Set the plan to the best-rate path from ``start`` (module docstring, step 1-2)."""
        self.n_plans += 1
        prior, miss, n_checked = self._prior, self._miss, self._n_checked
        remaining = sum(p * table[m] for p, table, m in zip(prior, miss, n_checked, strict=True))
        if remaining <= 0.0:
            self.reset()
            prior, n_checked = self._prior, self._n_checked
            remaining = sum(
                p * table[m] for p, table, m in zip(prior, miss, n_checked, strict=True)
            )
        checked, room_of, moves = self._checked, self._room_of, self._moves
        random = self._rng.random

        best_target, best_rate, n_ties = start, 0.0, 0
        room = room_of[start]
        if room >= 0 and not checked[start]:
            m = n_checked[room]
            best_rate = prior[room] * (miss[room][m] - miss[room][m + 1])
            n_ties = 1

        distance = {start: 0}
        gain = {start: 0.0}
        run_room = {start: -2}  # the room whose new cells the path is counting (-2: none yet)
        run_length = {start: 0}
        parent: dict[int, tuple[int, int]] = {}
        queue = deque([start])
        while queue:
            state = queue.popleft()
            d = distance[state]
            if d > 0:
                rate = gain[state] / d
                if rate > best_rate * (1 + _TIE):
                    best_target, best_rate, n_ties = state, rate, 1
                elif rate >= best_rate * (1 - _TIE) and rate > 0.0:
                    n_ties += 1
                    if random() * n_ties < 1.0:
                        best_target = state
            if remaining / (d + 1) <= best_rate * (1 - _TIE):
                break  # nothing farther can beat the best rate
            base_gain, base_room, base_run = gain[state], run_room[state], run_length[state]
            for target, action in moves[state]:
                room = room_of[target]
                run = base_run if room == base_room else 0
                step_gain = 0.0
                if room >= 0 and not checked[target]:
                    m = n_checked[room] + run
                    table = miss[room]
                    if m + 1 < len(table):
                        step_gain = prior[room] * (table[m] - table[m + 1])
                    run += 1
                total = base_gain + step_gain
                known = distance.get(target)
                if known is None:
                    distance[target] = d + 1
                    queue.append(target)
                elif known != d + 1 or total <= gain[target]:
                    continue
                gain[target] = total
                run_room[target] = room
                run_length[target] = run
                parent[target] = (state, action)

        actions: list[int] = []
        states: list[int] = []
        if best_target == start:  # stay to check the current cell (or nothing left to gain)
            actions.append(0)
            states.append(start)
        else:
            state = best_target
            while state != start:
                previous, action = parent[state]
                actions.append(action)
                states.append(previous)
                state = previous
        self._plan_actions = actions  # reversed: the next action is last
        self._plan_states = states
