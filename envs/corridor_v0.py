"""The 1D corridor of the paper's Fig. 3: no reward, the task is to get far.

| Import             | `from envs import corridor_v0`                               |
|--------------------|--------------------------------------------------------------|
| Registered as      | `mlmdp/corridor-v0` (parallel and aec), after `import envs`  |
| Actions            | Discrete                                                     |
| Parallel API       | Yes                                                          |
| Manual Control     | No                                                           |
| Agents             | `agents = ['forager_0', ..., 'forager_{n_agents-1}']`        |
| Agents             | `n_agents` (default 1)                                       |
| Action Shape       | (1,)                                                         |
| Action Values      | Discrete(5)                                                  |
| Observation Shape  | `()` index (0-d array), `(2,)` coords, `(n_states,)` onehot  |
| Observation Values | index `[0, n_states)`; coords `[0, n_states - 1]`; onehot {0, 1} |
| State Shape        | `(n_agents * n_states,)`                                     |
| State Values       | {0, 1}                                                       |

## Description
States ``0 .. n_states - 1`` in one row; every forager starts at the left end, state 0.
Coordinates are ``(row, col)`` with origin ``(0, 0)`` at the left end (the row is always 0),
so the state index equals the column. Passive dynamics: uniform over ``{s - 1, s, s + 1}``
inside, ``{s, s ± 1}`` (1/2 each) at the ends (``env.unwrapped.passive_dynamics()``).

## Action Space
``Discrete(5)``: 0 stay, 1 up, 2 down, 3 left, 4 right. Up and down, and moves past an
end, leave the forager where it is. Foragers may share a cell.

## Observation Space
``observation="index"`` (default, for tabular agents): the state as a read-only 0-d
``int64`` array in ``Box(0, n_states - 1, shape=(), dtype=int64)`` (``int(obs)``,
``q[obs]`` work as with an int; why 0-d and ``Box``: :mod:`envs._grid_env`).
``"coords"``: float32 ``(row, col)``, ``Box`` with high ``(1, n_states - 1)`` (a 1-cell
dimension gets high 1, so the box is not degenerate). ``"onehot"``: float32 of shape
``(n_states,)``.

## Rewards
Always 0.0.

## Episode End
No termination. Every forager is truncated together after ``max_cycles`` steps.

## Information
Per forager, ints (the same keys as the foraging environments, plus ``furthest``):
``room`` (always 0: the corridor is one room);
``goal_room`` (always -1: no goal); ``goals`` (always 0); ``furthest``, the largest state
index this forager has reached this episode. The current state is the ``"index"``
observation, and ``env.unwrapped.positions`` for any observation type.

## Arguments
``corridor_v0.parallel_env(n_states=200, n_agents=1, max_cycles=1000,
observation="index", render_mode=None)``; ``env()`` and ``raw_env()`` take the same.

## Version History
* v0: initial release (``metadata["id"]``, ``metadata["version"]``: 0).
"""

from __future__ import annotations

from envs._grid_env import GridWorldEnv, aec_factories
from envs.layout import GridLayout


class CorridorEnv(GridWorldEnv):
    """The corridor as a PettingZoo ``ParallelEnv`` (see the module docstring)."""

    metadata = {
        **GridWorldEnv.metadata,
        "name": "corridor_v0",
        "id": "mlmdp/corridor-v0",
        "version": 0,
    }

    def __init__(
        self,
        n_states: int = 200,
        n_agents: int = 1,
        max_cycles: int = 1000,
        observation: str = "index",
        render_mode: str | None = None,
    ) -> None:
        super().__init__(
            GridLayout.corridor(n_states),
            n_agents=n_agents,
            max_cycles=max_cycles,
            observation=observation,
            render_mode=render_mode,
        )
        self.n_states = self.layout.n_states
        self._furthest: list[int] = []

    def _start_task(self) -> None:
        self._furthest = list(self._positions)

    def _apply_rules(
        self, agents: list[str], positions: list[int]
    ) -> tuple[dict[str, float], dict[str, dict[str, int]]]:
        self._furthest = list(map(max, self._furthest, positions))
        return self._no_rewards.copy(), self._infos(agents, positions)

    def _infos(self, agents: list[str], positions: list[int]) -> dict[str, dict[str, int]]:
        return {
            agent: {"room": 0, "goal_room": -1, "goals": 0, "furthest": best}
            for agent, best in zip(agents, self._furthest, strict=True)
        }


parallel_env = CorridorEnv
raw_env, env = aec_factories(parallel_env)
