"""The parallel grid world that every environment in :mod:`envs` builds on.

It owns what the corridor and the foraging tasks share: the fixed agent set
``forager_0 .. forager_{n-1}``, the spaces, action checking, moves through the layout's
``move_table``, observations, truncation at ``max_cycles``, the global state and rendering.
A task subclass adds its rules through hooks: ``_start_task`` (at reset), ``_apply_rules``
(rewards and infos of a step), ``_infos``, and ``_task_rows``/``_task_state`` (its part of
``state()``).

Hot-path note: actions arrive and observations leave as per-agent dicts, so a step is
O(n_agents) Python work anyway, and its cost is measured against a minimal env that only
moves agents (``benchmarks/env_speed.py``). Positions are a Python list moved through a
Python copy of the move table. Python lookups measured 2-3x faster than numpy fancy
indexing (plus the ``tolist()`` the dicts need) for 1 and 16 foragers, and still faster at
256. The valid path does no per-action type check: each row of the fast table is keyed by
the ``id`` of the five int objects 0..4 (CPython's small ints, one object per value for
the life of the process), so only those exact objects find a row entry; anything else (a
bool, a float, a numpy integer, an int subclass, an unknown or missing agent) misses and
goes to the checked path, which accepts or rejects it as :meth:`GridWorldEnv.check_action`
says. A miss only costs time, never a wrong move (on other Pythons than CPython the fast
table is empty and every step takes the checked path).

Observations: every form is a numpy array in a ``Box``, as PettingZoo's checks expect
(``api_test`` warns "Observation is not a NumPy array" otherwise) and as SuperSuit's
observation wrappers need (they read the ``Box``'s low, high, shape and dtype). The
default ``"index"`` is the state as a **0-d int64 array** in
``Box(0, n_states - 1, shape=(), dtype=int64)``:

* 0-d rather than shape ``(1,)``: a 0-d integer array behaves like the int it holds, so
  tabular code keeps working unchanged (``int(obs)``, ``q[obs]`` is a row of ``q``, a
  list index, ``obs == 3`` is one bool; ``Box.contains`` and ``Discrete.contains`` both
  accept it), whereas ``q[obs]`` with a ``(1,)`` array is silently a ``(1, n)`` block,
  ``int()`` of it is an error in numpy 2, and PettingZoo's ``api_test`` warns
  "Observation is a single number". Like every array it is unhashable: key dicts and
  sets by ``int(obs)``. SuperSuit's ``dtype_v0``, ``flatten_v0``, ``black_death_v3`` and
  vector envs take it as it is; its wrappers written for 1-D or larger observations
  (``pad_observations_v0``, ``normalize_obs_v0``, ``frame_stack_v1``,
  ``agent_indicator_v0``, ``max_observation_v0``) go after ``flatten_v0``, which gives
  the ``(1,)`` form (tests/test_envs_ecosystem.py runs these pipelines).
* ``Box`` rather than ``Discrete``: SuperSuit's wrappers and vector envs take ``Box``
  spaces only; the number of states is ``int(space.high) + 1`` (or ``layout.n_states``).
* int64: the state exactly, and the dtype the observation had before it was an array.
* Shared and read-only: one array per state, made at construction and returned whenever
  a forager is there, so an observation cannot be changed in place (like the immutable
  ``np.int64`` it replaces; ``obs.copy()`` gives a writable one) and a step costs no more
  than before. A fresh array per forager and step measured 13-37% more step time for
  1-16 foragers (``benchmarks/env_speed.py``), over its 2x budget at 16.

``"coords"`` and ``"onehot"`` are fresh float32 arrays on every step (writable). For
neural-network learners (Stable-Baselines3, RLlib) ``"onehot"`` is the 1-D vector their
default networks expect; a state number fed as one float is a poor input.
"""

from __future__ import annotations

import functools
import inspect
import sys
from collections.abc import Callable, Iterator, Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
import pettingzoo
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec
from pettingzoo.utils.wrappers import BaseWrapper

from envs import _identity  # noqa: F401  (refuses a foreign top-level 'envs')
from envs.layout import ACTION_NAMES, N_ACTIONS, GridLayout
from envs.render import GridRenderer

OBSERVATIONS = ("index", "coords", "onehot")
RENDER_MODES = ["ansi", "rgb_array", "human"]
AGENT_PREFIX = "forager_"

_ACTION_HELP = ", ".join(f"{index} {name}" for index, name in enumerate(ACTION_NAMES))


class GridWorldEnv(ParallelEnv[str, Any, int]):
    """Foragers moving on a :class:`GridLayout` (base class; see the concrete environments).

    Args:
        layout: the grid.
        n_agents: number of foragers (>= 1).
        max_cycles: steps after which every forager is truncated (>= 1).
        observation: ``"index"``, ``"coords"`` or ``"onehot"``.
        render_mode: ``None``, ``"ansi"``, ``"rgb_array"`` or ``"human"``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "grid_world",
        "render_modes": RENDER_MODES,
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        layout: GridLayout,
        *,
        n_agents: int,
        max_cycles: int,
        observation: str,
        render_mode: str | None,
    ) -> None:
        if not isinstance(layout, GridLayout):
            raise TypeError(f"layout must be a GridLayout, got {type(layout).__name__}")
        n_agents = _positive_int("n_agents", n_agents)
        self.max_cycles = _positive_int("max_cycles", max_cycles)
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.layout = layout
        self.n_agents = n_agents
        self.observation = observation
        self.render_mode = render_mode
        self.possible_agents = [f"{AGENT_PREFIX}{index}" for index in range(n_agents)]
        self._agent_index = {agent: index for index, agent in enumerate(self.possible_agents)}
        # A live step always has every forager (they are all truncated together), so its
        # constant per-agent dicts are copies of these (a copy is cheaper than fromkeys).
        self._no_rewards = dict.fromkeys(self.possible_agents, 0.0)
        self._all_false = dict.fromkeys(self.possible_agents, False)
        self._observation_spaces = {
            agent: _observation_space(layout, observation) for agent in self.possible_agents
        }
        self._action_spaces = {agent: spaces.Discrete(N_ACTIONS) for agent in self.possible_agents}
        self.state_space = spaces.Box(
            0.0, 1.0, shape=(self._state_rows() * layout.n_states,), dtype=np.float32
        )
        self._moves = layout.move_table.tolist()
        self._fast_moves = [
            dict(zip(_ACTION_IDS, row, strict=True)) if _ACTION_IDS else {} for row in self._moves
        ]
        self._room_of = layout.room_labels.tolist()
        self._observe_all = _observer(layout, observation)
        self._renderer = GridRenderer(layout) if render_mode is not None else None
        self.agents: list[str] = []
        self.np_random: np.random.Generator | None = None
        self._positions: list[int] = []
        self._cycle = 0
        self._has_reset = False

    # ---------------------------------------------------------------- PettingZoo API
    def observation_space(self, agent: str) -> spaces.Space:
        """The observation space of ``agent`` (the same object on every call)."""
        return self._observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(5)``: 0 stay, 1 up, 2 down, 3 left, 4 right (the same object each call)."""
        return self._action_spaces[self._known(agent)]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, int]]]:
        """Start an episode; ``seed`` reseeds the generator, ``options`` is accepted and unused.

        Without a seed the generator is kept (or, on a first reset, made from fresh entropy).
        """
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise ValueError(f"seed must be an int or None, got {seed!r}")
            self.np_random, _ = seeding.np_random(int(seed))
        elif self.np_random is None:
            self.np_random, _ = seeding.np_random(None)
        starts = self.layout.start_states.tolist()
        self._positions = [starts[index % len(starts)] for index in range(self.n_agents)]
        self._cycle = 0
        self.agents = self.possible_agents[:]
        self._has_reset = True
        self._start_task()
        observations = dict(zip(self.agents, self._observe_all(self._positions), strict=True))
        if self.render_mode == "human":
            self.render()
        return observations, self._infos(self.agents, self._positions)

    def step(self, actions: Mapping[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        """Move every forager, apply the task's rules, and report per-agent results.

        Raises:
            ValueError: before ``reset``, after the episode ended, for an action outside
                ``Discrete(5)``, an unknown agent, or a missing live agent. Nothing changes.
        """
        agents = self.agents
        table = self._fast_moves
        # Fast path: every live agent has one of the int objects 0..4 and nothing else is
        # there (rows are keyed by their ids, see the module docstring). Anything else,
        # including no live agents at all, takes the checked path, which raises or accepts.
        try:
            positions = [
                table[state][id(actions[a])]
                for a, state in zip(agents, self._positions, strict=False)
            ]
            plain = len(actions) == len(positions) != 0
        except (AttributeError, KeyError, TypeError):
            plain = False
        if not plain:
            moves = self._checked_actions(actions)
            table = self._moves
            positions = [
                table[state][move] for state, move in zip(self._positions, moves, strict=True)
            ]
        self._positions = positions
        self._cycle += 1
        rewards, infos = self._apply_rules(agents, positions)
        observations = dict(zip(agents, self._observe_all(positions), strict=False))
        terminations = self._all_false.copy()
        if self._cycle < self.max_cycles:
            truncations = terminations.copy()
        else:
            truncations = dict.fromkeys(agents, True)
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def check_action(self, agent: str, action: Any) -> int:
        """``action`` as an int if it is a valid action of live ``agent``, else ValueError.

        Accepted: Python ints and numpy integers (also 0-d integer arrays) in 0 .. 4.
        Rejected: bool, float (even 2.0), NaN, None, str and anything else.
        """
        if agent not in self._agent_index:
            raise ValueError(
                f"unknown agent {agent!r} with action {action!r}; "
                f"the agents are {self.possible_agents}"
            )
        if type(action) is int and 0 <= action < N_ACTIONS:
            return action
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action[()]
        if isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_)):
            if 0 <= action < N_ACTIONS:
                return int(action)
        raise ValueError(
            f"invalid action for agent {agent!r}: {action!r} (type {type(action).__name__}) "
            f"is not in Discrete({N_ACTIONS}); expected an int: {_ACTION_HELP}"
        )

    def state(self) -> np.ndarray:
        """The global state, float32 of shape ``state_space.shape``, values 0 or 1.

        Rows of ``n_states`` entries, flattened: one one-hot position row per forager (agent
        order), then the task's rows (foraging: the rewarded-cell mask of each goal).
        """
        self._require_reset("state()")
        n_states = self.layout.n_states
        grid = np.zeros((self._state_rows(), n_states), dtype=np.float32)
        grid[np.arange(self.n_agents), self._positions] = 1.0
        self._task_state(grid[self.n_agents :])
        return grid.ravel()

    @property
    def spec(self) -> pettingzoo.EnvSpec:
        """This environment's registration, with the arguments it was made with.

        ``id`` (``metadata["id"]``, e.g. ``"mlmdp/rooms_foraging-v0"``) names the
        environment and its version (``spec.version``, also ``metadata["version"]``);
        ``entry_point`` is the parallel one, ``max_cycles`` and ``kwargs`` are this env's
        (a layout as its map text; the defaults are the registered spec's,
        ``pettingzoo.spec("parallel", id)``). ``pettingzoo.make("parallel", env.spec)``
        makes an environment like this one. A new spec on every call (specs are immutable).
        """
        registered = pettingzoo.spec("parallel", self.metadata["id"])
        kwargs = {name: getattr(self, name) for name in argument_defaults(type(self))}
        kwargs = {
            name: value.text if isinstance(value, GridLayout) else value
            for name, value in kwargs.items()
        }
        max_cycles = kwargs.pop("max_cycles")
        return pettingzoo.EnvSpec(
            id=registered.id,
            entry_point=registered.entry_point,
            kwargs=kwargs,
            max_cycles=max_cycles,
        )

    @property
    def positions(self) -> dict[str, int]:
        """A copy of every forager's state index (empty before the first reset)."""
        return dict(zip(self.possible_agents, self._positions, strict=True))

    def passive_dynamics(self):
        """The layout's uniform passive dynamics (a fresh CSR copy; see GridLayout)."""
        return self.layout.passive_dynamics()

    def render(self, *_: Any) -> str | np.ndarray | None:
        """Render in the mode fixed at construction; extra positional arguments are ignored.

        ``ansi``: str; ``rgb_array``: uint8 (rows*8, cols*8, 3); ``human``: prints, returns None.
        """
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() was called without a render_mode; pass render_mode= to the constructor"
            )
            return None
        self._require_reset("render()")
        if self.render_mode == "rgb_array":
            return self._renderer.rgb(self._positions, self._rewarded_states())
        text = self._renderer.ansi(self._positions, self._rewarded_states())
        if self.render_mode == "human":
            print(text + "\n")
            return None
        return text

    def close(self) -> None:
        """Nothing to release (no window is ever opened)."""

    # ------------------------------------------------------------------- task hooks
    def _start_task(self) -> None:
        """Set up the task after positions and the generator are ready."""

    def _apply_rules(
        self, agents: list[str], positions: list[int]
    ) -> tuple[dict[str, float], dict[str, dict[str, int]]]:
        """Rewards and infos of the step that just moved the foragers to ``positions``."""
        return self._no_rewards.copy(), self._infos(agents, positions)

    def _infos(self, agents: list[str], positions: list[int]) -> dict[str, dict[str, int]]:
        raise NotImplementedError

    def _task_rows(self) -> int:
        """How many rows of ``n_states`` the task adds to ``state()``."""
        return 0

    def _task_state(self, rows: np.ndarray) -> None:
        """Fill the task's rows of the state (array of shape (_task_rows(), n_states))."""

    def _rewarded_states(self) -> list[int]:
        """States drawn as rewarded by ``render``."""
        return []

    # --------------------------------------------------------------------- helpers
    def _state_rows(self) -> int:
        return self.n_agents + self._task_rows()

    def _known(self, agent: str) -> str:
        if agent not in self._agent_index:
            raise ValueError(f"unknown agent {agent!r}; the agents are {self.possible_agents}")
        return agent

    def _require_reset(self, what: str) -> None:
        if not self._has_reset:
            raise ValueError(f"{what} was called before reset(); call reset() first")

    def _require_live_agents(self) -> None:
        self._require_reset("step()")
        if not self.agents:
            raise ValueError(
                f"step() was called after the episode ended (all agents were truncated at "
                f"max_cycles={self.max_cycles}); call reset() first"
            )

    def _checked_actions(self, actions: Mapping[str, Any]) -> list[int]:
        """The actions as ints in agent order; raises before anything changes."""
        agents = self.agents
        if not agents:
            self._require_live_agents()
        if not isinstance(actions, Mapping):
            raise ValueError(
                f"actions must be a dict of agent -> action, got {type(actions).__name__}"
            )
        moves = []
        append = moves.append
        missing = _MISSING
        for agent in agents:
            action = actions.get(agent, missing)
            if type(action) is int and 0 <= action < N_ACTIONS:
                append(action)
            elif action is missing:
                raise ValueError(
                    f"actions is missing live agent {agent!r} (no value given); "
                    f"every live agent must act, the live agents are {agents}"
                )
            else:
                append(self.check_action(agent, action))
        if len(actions) != len(agents):
            live = set(agents)
            for agent, action in actions.items():
                if agent not in live:
                    raise ValueError(
                        f"actions holds unknown agent {agent!r} with action {action!r}; "
                        f"the live agents are {agents}"
                    )
        return moves

    def __str__(self) -> str:
        return self.metadata["name"]


class ActionCheckWrapper(BaseWrapper):
    """AEC wrapper: rejects an invalid action with ValueError when it is given.

    Without it the AEC view would only notice at the end of the cycle. A truncated agent
    must step with ``None``, as in every PettingZoo AEC environment.
    """

    def step(self, action: Any) -> None:
        agent = self.env.agent_selection
        if not (self.env.terminations[agent] or self.env.truncations[agent]):
            self.env.unwrapped.check_action(agent, action)
        elif action is not None:
            raise ValueError(f"agent {agent!r} is done and must step with None, got {action!r}")
        super().step(action)

    def __str__(self) -> str:
        return str(self.env)


def argument_defaults(env_class: type[GridWorldEnv]) -> dict[str, Any]:
    """The keyword arguments of ``env_class`` with their defaults (what is registered)."""
    parameters = inspect.signature(env_class.__init__).parameters.values()
    return {p.name: p.default for p in parameters if p.default is not inspect.Parameter.empty}


def aec_factories(
    parallel_env: Callable[..., GridWorldEnv],
) -> tuple[Callable[..., AECEnv], Callable[..., AECEnv]]:
    """``raw_env`` and ``env`` (the AEC views) for a parallel environment class."""

    def raw_env(**kwargs: Any) -> AECEnv:
        """The AEC view of ``parallel_env(**kwargs)`` (order-enforcing)."""
        return parallel_to_aec(parallel_env(**kwargs))

    def env(**kwargs: Any) -> AECEnv:
        """The checked AEC environment: ``raw_env`` plus immediate action checks."""
        return wrappers.OrderEnforcingWrapper(ActionCheckWrapper(raw_env(**kwargs)))

    return raw_env, env


_MISSING = object()
# The ids of the int objects 0..4, in action order: the keys of the fast move table's rows.
# CPython keeps one object per small int, so these ids name exactly those ints; elsewhere
# the rows stay empty and every step takes the checked path.
_ACTION_IDS = tuple(map(id, range(N_ACTIONS))) if sys.implementation.name == "cpython" else ()


def _observation_space(layout: GridLayout, observation: str) -> spaces.Box:
    if observation == "index":
        # 0-d int64 (module docstring, "Observations"); n_states is int(high) + 1
        return spaces.Box(0, layout.n_states - 1, shape=(), dtype=np.int64)
    if observation == "coords":
        # A dimension of one cell gets high 1, not 0, so the Box is never degenerate.
        high = np.maximum([layout.rows - 1, layout.cols - 1], 1).astype(np.float32)
        return spaces.Box(np.zeros(2, dtype=np.float32), high, dtype=np.float32)
    return spaces.Box(0.0, 1.0, shape=(layout.n_states,), dtype=np.float32)


def _observer(layout: GridLayout, observation: str) -> Callable[[list[int]], Iterator[np.ndarray]]:
    """A function from the foragers' states to their observations (an iterator).

    ``"index"``: shared read-only 0-d arrays; ``"coords"``, ``"onehot"``: fresh arrays.
    """
    if observation == "index":
        # One read-only 0-d array per state, shared (module docstring, "Observations").
        indices = tuple(np.array(state, dtype=np.int64) for state in range(layout.n_states))
        for index in indices:
            index.flags.writeable = False
        return functools.partial(map, indices.__getitem__)
    if observation == "coords":
        coords = layout.cells.astype(np.float32)
        return functools.partial(map, lambda state: coords[state].copy())
    n_states = layout.n_states

    def onehot(state: int) -> np.ndarray:
        vector = np.zeros(n_states, dtype=np.float32)
        vector[state] = 1.0
        return vector

    return functools.partial(map, onehot)


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)
