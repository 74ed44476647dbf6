"""The foraging task of ``rooms_foraging_v0`` on any text-map layout.

| Import             | `from envs import grid_foraging_v0`                               |
|--------------------|-------------------------------------------------------------------|
| Registered as      | `mlmdp/grid_foraging-v0` (parallel and aec), after `import envs`  |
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
The layout is a :class:`envs.GridLayout`, a map string or the path of a map file: ``#``
wall, ``.`` floor, ``D`` door, ``S`` start, one line per row (see :mod:`envs.layout`).
Rooms are the floor regions once the doors are removed. Coordinates are ``(row, col)``
with origin ``(0, 0)`` at the map's top-left character, rows increasing downward; states
number the non-wall cells row-major. Foragers start on the ``S`` cells, assigned
round-robin in row-major order (forager ``i`` on ``S`` number ``i % n_starts``), or all on
the first floor cell if the map has no ``S``. The default layout, ``FOUR_ROOMS``, is
Sutton's 13 x 13 four rooms (100 room cells + 4 doors = 104 states).

The foraging rules are those of ``rooms_foraging_v0``: a goal room with
``floor(reward_fraction * cells in the room)`` rewarded cells, +1 for collecting one, then
the room's remaining rewards vanish and a new goal room is drawn among the other rooms.

## Action Space
``Discrete(5)``: 0 stay, 1 up, 2 down, 3 left, 4 right; a move into a wall stays.

## Observation Space
``observation="index"`` (default, for tabular agents): the state as a read-only 0-d
``int64`` array in ``Box(0, n_states - 1, shape=(), dtype=int64)`` (``int(obs)``,
``q[obs]`` work as with an int; why 0-d and ``Box``: :mod:`envs._grid_env`).
``"coords"``: float32 ``(row, col)`` in ``Box``; ``"onehot"``: float32 of shape
``(n_states,)`` (the one to give Stable-Baselines3 or RLlib networks).

## Rewards
+1.0 to a forager whose cell after the step is a rewarded cell of its goal (staying on one
counts); nothing is paid when a goal is drawn. Shared mode: every forager on a rewarded
cell after the step is paid, then the goal is redrawn once.

## Episode End
No termination. Every forager is truncated together after ``max_cycles`` steps.

## Information
Per forager, ints: ``room`` (-1 on a door), ``goal_room``, ``goals`` (rewards collected
so far). The current state is the ``"index"`` observation, and ``env.unwrapped.positions``
for any observation type.

## Arguments
``grid_foraging_v0.parallel_env(layout=FOUR_ROOMS, n_agents=1, reward_fraction=0.5,
goal_mode="independent", max_cycles=50_000, observation="index", render_mode=None)``;
``env()`` and ``raw_env()`` take the same. Every room must get at least one rewarded cell.

## Version History
* v0: initial release (``metadata["id"]``, ``metadata["version"]``: 0).
"""

from __future__ import annotations

import os

from envs._foraging import ForagingEnv
from envs._grid_env import aec_factories
from envs.layout import MAP_CHARACTERS, GridLayout

FOUR_ROOMS = """\
#############
#.....#.....#
#.....#.....#
#S....D.....#
#.....#.....#
#.....#.....#
##D####.....#
#.....###D###
#.....#.....#
#.....#.....#
#.....D.....#
#.....#.....#
#############"""


def as_layout(layout: GridLayout | str | os.PathLike[str]) -> GridLayout:
    """A GridLayout from a layout, a map string or a map file's path.

    A string with a newline, or made only of map characters, is a map; any other string
    (or a path object) is read as a file.
    """
    if isinstance(layout, GridLayout):
        return layout
    if isinstance(layout, os.PathLike):
        return GridLayout.from_file(layout)
    if not isinstance(layout, str):
        raise TypeError(
            f"layout must be a GridLayout, a map string or a path, got {type(layout).__name__}"
        )
    if "\n" in layout or set(layout.strip()) <= MAP_CHARACTERS:
        return GridLayout(layout)
    if not os.path.isfile(layout):
        raise ValueError(
            f"layout {layout!r} is neither a map (only '#', '.', 'D', 'S') nor an existing file"
        )
    return GridLayout.from_file(layout)


class GridForagingEnv(ForagingEnv):
    """Foraging on any layout as a PettingZoo ``ParallelEnv`` (see the module docstring)."""

    metadata = {
        **ForagingEnv.metadata,
        "name": "grid_foraging_v0",
        "id": "mlmdp/grid_foraging-v0",
        "version": 0,
    }

    def __init__(
        self,
        layout: GridLayout | str | os.PathLike[str] = FOUR_ROOMS,
        n_agents: int = 1,
        reward_fraction: float = 0.5,
        goal_mode: str = "independent",
        max_cycles: int = 50_000,
        observation: str = "index",
        render_mode: str | None = None,
    ) -> None:
        super().__init__(
            as_layout(layout),
            n_agents=n_agents,
            reward_fraction=reward_fraction,
            goal_mode=goal_mode,
            max_cycles=max_cycles,
            observation=observation,
            render_mode=render_mode,
        )


parallel_env = GridForagingEnv
raw_env, env = aec_factories(parallel_env)
