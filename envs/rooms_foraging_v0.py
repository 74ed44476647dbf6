"""The corridor of rooms foraging task of the paper's Fig. 4, for one or many foragers.

| Import             | `from envs import rooms_foraging_v0`                              |
|--------------------|-------------------------------------------------------------------|
| Registered as      | `mlmdp/rooms_foraging-v0` (parallel and aec), after `import envs` |
| Actions            | Discrete                                                          |
| Parallel API       | Yes                                                               |
| Manual Control     | No                                                                |
| Agents             | `agents = ['forager_0', ..., 'forager_{n_agents-1}']`             |
| Agents             | `n_agents` (default 1)                                            |
| Action Shape       | (1,)                                                              |
| Action Values      | Discrete(5)                                                       |
| Observation Shape  | `()` index (0-d array), `(2,)` coords, `(n_states,)` onehot       |
| Observation Values | index `[0, n_states)`; coords `[0, rows-1] x [0, cols-1]`; onehot {0, 1} |
| State Shape        | `((n_agents + n_goals) * n_states,)`, n_goals = n_agents or 1     |
| State Values       | {0, 1}                                                            |

## Description
``n_rooms`` rooms of ``room_size`` x ``room_size`` cells in a row, each joined to its
neighbours by a single door cell in the middle row of the shared wall. The map is
``room_size`` rows by ``n_rooms * room_size + n_rooms - 1`` columns; room ``r`` spans
columns ``r * (room_size + 1)`` to ``r * (room_size + 1) + room_size - 1``. The defaults
(20 rooms of 5 x 5) give 500 room cells + 19 doors = **519 states**. Coordinates are
``(row, col)`` with origin ``(0, 0)`` at the top-left cell of room 0, rows increasing
downward; states number the non-wall cells row-major (``env.unwrapped.layout.state_of``,
``cell_of``, ``room_of``; doors are room -1). Every forager starts at room 0's centre
(row ``room_size // 2``, column ``room_size // 2``).

A goal room is drawn uniformly; ``floor(reward_fraction * room_size**2)`` of its cells
(12 of 25 by default) are rewarded, drawn uniformly without replacement. When a forager
collects one, the room's remaining rewards vanish and a new goal room is drawn uniformly
among the *other* rooms. ``goal_mode="independent"`` gives each forager its own goal room;
``"shared"`` gives all one goal room (see Rewards). Foragers may share a cell. All draws
use one generator, seeded by ``reset(seed=...)``: one seed gives one goal-room sequence.

## Action Space
``Discrete(5)``: 0 stay, 1 up, 2 down, 3 left, 4 right; a move into a wall stays.

## Observation Space
``observation="index"`` (default, for tabular agents): the state as a read-only 0-d
``int64`` array in ``Box(0, n_states - 1, shape=(), dtype=int64)`` (``int(obs)``,
``q[obs]`` work as with an int; why 0-d and ``Box``: :mod:`envs._grid_env`).
``"coords"``: float32 ``(row, col)`` in ``Box``. ``"onehot"``: float32 of shape
``(n_states,)`` (the one to give Stable-Baselines3 or RLlib networks). All are numpy
arrays, so SuperSuit's ``Box`` wrappers apply. Foragers do not observe the rewards.

## Rewards
+1.0 to a forager whose cell *after* the step (after moving, staying or bumping a wall) is
a rewarded cell of its goal, else 0.0. Nothing is paid at the moment a goal is drawn: a
forager that finds a fresh reward under it is paid at its next step if it stays there.
Shared mode: every forager on a rewarded cell after the step is paid +1.0, then the room
is redrawn once. Independent mode: goals are handled in agent index order.

## Episode End
No termination. Every forager is truncated together after ``max_cycles`` steps.

## Information
Per forager, ints: ``room`` (its room, -1 on a door); ``goal_room`` (its
current goal room; shared mode: the shared one); ``goals`` (rewards it collected so far).
The current state is the ``"index"`` observation, and ``env.unwrapped.positions`` for any
observation type; ``env.unwrapped.goal_states`` and ``goal_rooms`` show the rewards.

## Arguments
``rooms_foraging_v0.parallel_env(n_rooms=20, room_size=5, n_agents=1,
reward_fraction=0.5, goal_mode="independent", max_cycles=50_000, observation="index",
render_mode=None)``; ``env()`` and ``raw_env()`` take the same.

## Version History
* v0: initial release (``metadata["id"]``, ``metadata["version"]``: 0).
"""

from __future__ import annotations

from envs._foraging import ForagingEnv
from envs._grid_env import aec_factories
from envs.layout import GridLayout


class RoomsForagingEnv(ForagingEnv):
    """The corridor of rooms foraging task as a PettingZoo ``ParallelEnv`` (module docstring)."""

    metadata = {
        **ForagingEnv.metadata,
        "name": "rooms_foraging_v0",
        "id": "mlmdp/rooms_foraging-v0",
        "version": 0,
    }

    def __init__(
        self,
        n_rooms: int = 20,
        room_size: int = 5,
        n_agents: int = 1,
        reward_fraction: float = 0.5,
        goal_mode: str = "independent",
        max_cycles: int = 50_000,
        observation: str = "index",
        render_mode: str | None = None,
    ) -> None:
        super().__init__(
            GridLayout.from_rooms_corridor(n_rooms, room_size),
            n_agents=n_agents,
            reward_fraction=reward_fraction,
            goal_mode=goal_mode,
            max_cycles=max_cycles,
            observation=observation,
            render_mode=render_mode,
        )
        self.n_rooms = int(n_rooms)
        self.room_size = int(room_size)


parallel_env = RoomsForagingEnv
raw_env, env = aec_factories(parallel_env)
