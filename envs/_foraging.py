"""The foraging task shared by ``rooms_foraging_v0`` and ``grid_foraging_v0``.

Rules (the paper's Fig. 4 task, generalised to any layout and many foragers):

* A *goal* is a room plus its rewarded cells: ``floor(reward_fraction * len(room))`` cells
  of the room drawn uniformly without replacement.
* At reset each goal's room is drawn uniformly over all rooms.
* After every step a forager whose new cell (after its move, including "stay" and a move
  into a wall) is a rewarded cell of its goal is paid +1.0. Nothing is paid when a goal is
  drawn, so a forager that finds a reward under it is paid at its next step if it stays.
* A paid goal loses all its remaining rewarded cells and draws a new room uniformly over
  the *other* rooms (the same room if there is only one), then new rewarded cells.
* ``goal_mode="independent"``: one goal per forager, seen only by it; goals are drawn and
  redrawn in agent index order. ``"shared"``: one goal for everyone; every forager on a
  rewarded cell after the step is paid, then the goal is redrawn once.
* Foragers may share a cell. All draws use the environment's one generator ``np_random``.
"""

from __future__ import annotations

import numpy as np

from envs._grid_env import GridWorldEnv
from envs.layout import GridLayout

GOAL_MODES = ("independent", "shared")


class ForagingEnv(GridWorldEnv):
    """Foragers on a :class:`GridLayout` looking for rewards in goal rooms (rules above).

    Args:
        layout: the grid; it must have at least one room.
        n_agents: number of foragers.
        reward_fraction: share of a goal room's cells that are rewarded, in (0, 1]; every
            room must get at least one rewarded cell.
        goal_mode: ``"independent"`` or ``"shared"``.
        max_cycles, observation, render_mode: as in :class:`GridWorldEnv`.
    """

    def __init__(
        self,
        layout: GridLayout,
        *,
        n_agents: int,
        reward_fraction: float,
        goal_mode: str,
        max_cycles: int,
        observation: str,
        render_mode: str | None,
    ) -> None:
        if goal_mode not in GOAL_MODES:
            raise ValueError(f"goal_mode must be one of {GOAL_MODES}, got {goal_mode!r}")
        if (
            isinstance(reward_fraction, bool)
            or not isinstance(reward_fraction, (int, float, np.floating, np.integer))
            or not 0.0 < reward_fraction <= 1.0
        ):
            raise ValueError(f"reward_fraction must be in (0, 1], got {reward_fraction!r}")
        if not isinstance(layout, GridLayout):
            raise TypeError(f"layout must be a GridLayout, got {type(layout).__name__}")
        if layout.n_rooms == 0:
            raise ValueError("layout has no room to put goals in")
        self.goal_mode = goal_mode
        self.reward_fraction = float(reward_fraction)
        self._room_cells = layout.rooms
        # floor, forgiving float error (0.29 * 100 is 28.999999999999996)
        self._n_rewarded = [
            int(np.floor(self.reward_fraction * len(cells) + 1e-9)) for cells in layout.rooms
        ]
        for room, count in enumerate(self._n_rewarded):
            if count == 0:
                raise ValueError(
                    f"reward_fraction={reward_fraction!r} gives no rewarded cell in room {room} "
                    f"({len(layout.rooms[room])} cells); raise it to at least "
                    f"{1 / len(layout.rooms[room]):.3g}"
                )
        super().__init__(
            layout,
            n_agents=n_agents,
            max_cycles=max_cycles,
            observation=observation,
            render_mode=render_mode,
        )
        n_goals = self._task_rows()
        independent = goal_mode == "independent"
        self._goal_of_agent = list(range(self.n_agents)) if independent else [0] * self.n_agents
        self._goal_rooms = [0] * n_goals
        # Each goal's rewarded states; a set is changed in place so that the per-agent list of
        # references (shared mode: one set repeated) stays valid.
        self._rewarded: list[set[int]] = [set() for _ in range(n_goals)]
        self._agent_rewarded = [self._rewarded[goal] for goal in self._goal_of_agent]
        self._agent_goal_rooms = [0] * self.n_agents
        self._goals = [0] * self.n_agents
        # With one goal (shared mode, or one forager) "is anybody paid" is one isdisjoint.
        self._only_rewarded = self._rewarded[0] if n_goals == 1 else None
        # Infos without building them per step: per forager one template info dict per room
        # (the last one, index -1, for doors), and per state a reference to its room's
        # template; a step returns copies. Templates change in place (_sync_infos) whenever
        # the forager's goal room or goal count does.
        room_ids = [*range(layout.n_rooms), -1]
        self._info_templates = [
            [{"room": room, "goal_room": 0, "goals": 0} for room in room_ids]
            for _ in range(self.n_agents)
        ]
        self._info_rows = [
            [templates[room] for room in self._room_of] for templates in self._info_templates
        ]

    # ------------------------------------------------------------------ public view
    @property
    def goal_states(self) -> dict[str, np.ndarray]:
        """Each forager's currently rewarded states, ascending (a copy)."""
        return {
            agent: np.array(sorted(self._rewarded[goal]), dtype=np.int64)
            for agent, goal in zip(self.possible_agents, self._goal_of_agent, strict=True)
        }

    @property
    def goal_rooms(self) -> dict[str, int]:
        """Each forager's current goal room (in shared mode the same for all)."""
        return dict(zip(self.possible_agents, self._agent_goal_rooms, strict=True))

    # ------------------------------------------------------------------- task hooks
    def _task_rows(self) -> int:
        return self.n_agents if self.goal_mode == "independent" else 1

    def _start_task(self) -> None:
        self._goals = [0] * self.n_agents
        n_rooms = self.layout.n_rooms
        for goal in range(len(self._goal_rooms)):
            self._place_goal(goal, int(self.np_random.integers(n_rooms)))
        for index in range(self.n_agents):
            self._sync_infos(index)

    def _apply_rules(
        self, agents: list[str], positions: list[int]
    ) -> tuple[dict[str, float], dict[str, dict[str, int]]]:
        only = self._only_rewarded
        if only is not None:
            paid = not only.isdisjoint(positions)
        else:
            paid = any(map(set.__contains__, self._agent_rewarded, positions))
        if paid:
            rewards = dict(zip(agents, self._pay(positions), strict=True))
        else:
            rewards = self._no_rewards.copy()
        # _infos inline (the hot path)
        infos = {
            agent: row[state].copy()
            for agent, row, state in zip(agents, self._info_rows, positions, strict=False)
        }
        return rewards, infos

    def _infos(self, agents: list[str], positions: list[int]) -> dict[str, dict[str, int]]:
        """``{"room", "goal_room", "goals"}`` per forager: fresh copies of its templates."""
        return {
            agent: row[state].copy()
            for agent, row, state in zip(agents, self._info_rows, positions, strict=True)
        }

    def _task_state(self, rows: np.ndarray) -> None:
        for goal, states in enumerate(self._rewarded):
            if states:
                rows[goal, list(states)] = 1.0

    def _rewarded_states(self) -> list[int]:
        return sorted(set().union(*self._rewarded))

    # --------------------------------------------------------------------- helpers
    def _pay(self, positions: list[int]) -> list[float]:
        """Pay every forager on a rewarded cell of its goal, then redraw the paid goals."""
        paid = list(map(set.__contains__, self._agent_rewarded, positions))
        emptied: dict[int, None] = {}
        for index, hit in enumerate(paid):
            if hit:
                self._goals[index] += 1
                emptied[self._goal_of_agent[index]] = None
        for goal in emptied:  # agent index order; one redraw per goal
            self._redraw(goal)
        for index, goal in enumerate(self._goal_of_agent):
            if goal in emptied:
                self._sync_infos(index)
        return [1.0 if hit else 0.0 for hit in paid]

    def _sync_infos(self, index: int) -> None:
        """Write forager ``index``'s goal room and goal count into its info templates."""
        room, goals = self._agent_goal_rooms[index], self._goals[index]
        for template in self._info_templates[index]:
            template["goal_room"] = room
            template["goals"] = goals

    def _redraw(self, goal: int) -> None:
        """Move ``goal`` to a room drawn uniformly among the others."""
        n_rooms = self.layout.n_rooms
        current = self._goal_rooms[goal]
        if n_rooms == 1:
            room = current
        else:
            room = int(self.np_random.integers(n_rooms - 1))
            room += room >= current
        self._place_goal(goal, room)

    def _place_goal(self, goal: int, room: int) -> None:
        cells = self._room_cells[room]
        chosen = self.np_random.choice(cells, size=self._n_rewarded[room], replace=False)
        self._goal_rooms[goal] = room
        self._rewarded[goal].clear()
        self._rewarded[goal].update(chosen.tolist())
        for index, owner in enumerate(self._goal_of_agent):
            if owner == goal:
                self._agent_goal_rooms[index] = room
