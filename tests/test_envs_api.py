"""PettingZoo's own checks, and ours, on every environment with 1 and 3 foragers.

Every layout here is non-square (corridors are 1 x n, the rooms corridor 3 x 15, the grid
map 3 x 9). PettingZoo's checks run with UserWarnings turned into errors, except two
warnings that the spaces imply: ``"index"`` observations are numpy scalars, not arrays,
and a ``"coords"`` observation at the top-left cell is (0, 0).
"""

from __future__ import annotations

import contextlib
import functools
import types
import warnings
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)
from pettingzoo.utils.conversions import aec_to_parallel

import envs
from envs import corridor_v0, grid_foraging_v0, rooms_foraging_v0

# 3 rows x 9 columns: room 0 = columns 0-2, a door at (1, 3), room 1 = columns 4-8.
GRID_MAP = """
S..#....S
...D.....
...#....S
"""


@dataclass(frozen=True)
class Case:
    module: types.ModuleType
    kwargs: dict[str, Any] = field(default_factory=dict)

    def parallel(self, **extra: Any) -> pettingzoo.ParallelEnv:
        return self.module.parallel_env(**{**self.kwargs, **extra})

    def aec(self, **extra: Any) -> pettingzoo.AECEnv:
        return self.module.env(**{**self.kwargs, **extra})

    def as_module(self, **extra: Any) -> types.SimpleNamespace:
        """What ``max_cycles_test`` wants: an object with ``parallel_env`` and ``env``."""
        kwargs = {**self.kwargs, **extra}
        return types.SimpleNamespace(
            parallel_env=functools.partial(self.module.parallel_env, **kwargs),
            env=functools.partial(self.module.env, **kwargs),
        )


CASES = {
    "corridor-1": Case(corridor_v0, {"n_states": 12}),
    "corridor-3": Case(corridor_v0, {"n_states": 12, "n_agents": 3}),
    "rooms-1": Case(rooms_foraging_v0, {"n_rooms": 3, "room_size": 3}),
    "rooms-3": Case(rooms_foraging_v0, {"n_rooms": 3, "room_size": 3, "n_agents": 3}),
    "rooms-3-shared": Case(
        rooms_foraging_v0, {"n_rooms": 3, "room_size": 3, "n_agents": 3, "goal_mode": "shared"}
    ),
    "grid-1": Case(grid_foraging_v0, {"layout": GRID_MAP}),
    "grid-3": Case(grid_foraging_v0, {"layout": GRID_MAP, "n_agents": 3}),
    "grid-3-shared": Case(
        grid_foraging_v0, {"layout": GRID_MAP, "n_agents": 3, "goal_mode": "shared"}
    ),
}
OBSERVATIONS = ["index", "coords", "onehot"]
CYCLES = 200

cases = pytest.mark.parametrize("case", list(CASES.values()), ids=list(CASES))
observations = pytest.mark.parametrize("observation", OBSERVATIONS)


@contextlib.contextmanager
def strict_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        warnings.filterwarnings("ignore", "Observation is not a NumPy array", UserWarning)
        warnings.filterwarnings("ignore", "Observation numpy array is all zeros", UserWarning)
        yield


# ------------------------------------------------------------------ PettingZoo checks
@cases
@observations
def test_parallel_api(case, observation):
    with strict_warnings():
        parallel_api_test(case.parallel(observation=observation), num_cycles=CYCLES)


@cases
@observations
def test_aec_api(case, observation):
    with strict_warnings():
        api_test(case.aec(observation=observation), num_cycles=CYCLES)


@cases
def test_parallel_seed(case):
    with strict_warnings():
        parallel_seed_test(functools.partial(case.parallel, max_cycles=CYCLES), num_cycles=CYCLES)


@cases
def test_aec_seed(case):
    with strict_warnings():
        seed_test(functools.partial(case.aec, max_cycles=CYCLES), num_cycles=CYCLES)


@cases
def test_max_cycles(case):
    with strict_warnings():
        max_cycles_test(case.as_module())


@cases
def test_render(case, capsys):
    with strict_warnings():
        render_test(case.aec)
    assert "#" in capsys.readouterr().out or case.module is corridor_v0


@cases
def test_state(case):
    with strict_warnings():
        state_test(case.aec(), case.parallel(), num_cycles=50)


def test_full_size_rooms_pass_the_parallel_and_aec_checks():
    case = Case(rooms_foraging_v0, {"n_agents": 3})
    with strict_warnings():
        parallel_api_test(case.parallel(), num_cycles=CYCLES)
        api_test(case.aec(observation="onehot"), num_cycles=50)


# --------------------------------------------------------------------- our own checks
def rollout(env: pettingzoo.ParallelEnv, seed: int, n_steps: int, action_seed: int = 0):
    """Everything the environment returned over ``n_steps`` seeded random steps."""
    record: list[Any] = [env.reset(seed=seed)]
    rng = np.random.default_rng(action_seed)
    for _ in range(n_steps):
        moves = rng.integers(5, size=len(env.agents)).tolist()
        record.append(env.step(dict(zip(env.agents, moves, strict=True))))
    record.append(env.state())
    return record


@cases
def test_thousand_steps_are_deterministic_from_one_seed(case):
    first = rollout(case.parallel(max_cycles=1000), seed=7, n_steps=1000)
    second = rollout(case.parallel(max_cycles=1000), seed=7, n_steps=1000)
    assert len(first) == 1002
    for step, (a, b) in enumerate(zip(first, second, strict=True)):
        assert data_equivalence(a, b), f"step {step} differs"
    assert first[-2][3] == dict.fromkeys(case.parallel().possible_agents, True)


@pytest.mark.parametrize("name", [n for n in CASES if not n.startswith("corridor")])
def test_the_environment_seed_drives_the_goals(name):
    case = CASES[name]
    goals = [
        [
            info["goal_room"]
            for step in rollout(case.parallel(), seed, 400)[1:-1]
            for info in step[4].values()
        ]
        for seed in (1, 2, 3)
    ]
    assert goals[0] != goals[1] or goals[0] != goals[2]


@cases
def test_reset_with_a_seed_repeats_and_without_continues(case):
    env = case.parallel()
    first = rollout(env, seed=3, n_steps=100)
    again = rollout(env, seed=3, n_steps=100)
    assert data_equivalence(first, again)
    fresh = case.parallel()
    fresh.reset(seed=3)
    fresh.reset()
    env.reset(seed=3)
    env.reset()
    if hasattr(env, "goal_states"):
        assert data_equivalence(env.goal_states, fresh.goal_states)
    unseeded = case.parallel()
    observations, infos = unseeded.reset()
    assert set(observations) == set(infos) == set(unseeded.possible_agents)


@cases
@observations
def test_observations_lie_in_their_spaces_with_the_space_dtype(case, observation):
    env = case.parallel(observation=observation)
    layout = env.unwrapped.layout
    observations_now, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        for agent, value in observations_now.items():
            space = env.observation_space(agent)
            assert space.contains(value)
            assert value.dtype == space.dtype
            state = env.unwrapped.positions[agent]
            if observation == "index":
                assert type(value) is np.int64 and value == state
            elif observation == "coords":
                assert value.tolist() == list(layout.cell_of(state))
            else:
                assert value.shape == (layout.n_states,) and value[state] == 1 and value.sum() == 1
        moves = rng.integers(5, size=len(env.agents)).tolist()
        observations_now, rewards, terminations, truncations, infos = env.step(
            dict(zip(env.agents, moves, strict=True))
        )
        assert all(type(r) is float for r in rewards.values())
        assert all(t is False for t in terminations.values())
        assert all(type(t) is bool for t in truncations.values())
        assert all(type(v) is int for info in infos.values() for v in info.values())


@cases
def test_spaces_are_fixed_objects_equal_across_agents(case):
    env = case.parallel(observation="coords")
    first, *others = env.possible_agents
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert env.action_space(agent) == gymnasium.spaces.Discrete(5)
    for agent in others:
        assert env.observation_space(agent) == env.observation_space(first)
        assert env.observation_space(agent) is not env.observation_space(first)
    layout = env.layout
    assert env.observation_space(first).high.tolist() == [
        max(layout.rows - 1, 1),
        max(layout.cols - 1, 1),
    ]
    assert env.possible_agents == [f"forager_{i}" for i in range(len(env.possible_agents))]


def test_index_and_onehot_spaces():
    env = rooms_foraging_v0.parallel_env()
    assert env.observation_space("forager_0") == gymnasium.spaces.Discrete(519)
    onehot = rooms_foraging_v0.parallel_env(observation="onehot")
    assert onehot.observation_space("forager_0").shape == (519,)
    assert onehot.observation_space("forager_0").dtype == np.float32


@pytest.mark.parametrize("observation", ["index", "onehot"])
def test_supersuit_vector_env_smoke(observation):
    import supersuit

    par = rooms_foraging_v0.parallel_env(
        n_rooms=3, room_size=3, n_agents=3, observation=observation, max_cycles=20
    )
    vec = supersuit.pettingzoo_env_to_vec_env_v1(par)
    vec = supersuit.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="gymnasium")
    obs, _ = vec.reset(seed=0)
    expected_shape = (6,) if observation == "index" else (6, 29)
    assert obs.shape == expected_shape
    total_truncations = 0
    rng = np.random.default_rng(0)
    for _ in range(45):
        obs, rewards, terminations, truncations, infos = vec.step(rng.integers(5, size=6))
        assert obs.shape == expected_shape
        assert rewards.shape == (6,) and not terminations.any()
        total_truncations += int(truncations.sum())
    assert total_truncations == 2 * 6  # every copy truncated at steps 20 and 40
    vec.close()


# ------------------------------------------------------------- factories and registry
@pytest.mark.parametrize(
    ("env_id", "module", "n_states"),
    [
        ("mlmdp/corridor-v0", corridor_v0, 200),
        ("mlmdp/rooms_foraging-v0", rooms_foraging_v0, 519),
        ("mlmdp/grid_foraging-v0", grid_foraging_v0, 104),
    ],
)
def test_registered_on_import(env_id, module, n_states):
    assert env_id in pettingzoo.parallel_registry and env_id in pettingzoo.aec_registry
    parallel = pettingzoo.make("parallel", env_id, n_agents=2, max_cycles=9)
    assert isinstance(parallel, module.parallel_env)
    assert parallel.possible_agents == ["forager_0", "forager_1"]
    assert parallel.max_cycles == 9 and parallel.layout.n_states == n_states
    aec = pettingzoo.make("aec", env_id.split("-v")[0])  # latest version
    assert isinstance(aec, pettingzoo.AECEnv)
    assert isinstance(aec.unwrapped, module.parallel_env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        import importlib

        importlib.reload(envs)  # registering again does not warn


@pytest.mark.parametrize("module", [corridor_v0, rooms_foraging_v0, grid_foraging_v0])
def test_factories_and_metadata(module):
    parallel = module.parallel_env()
    assert parallel.unwrapped is parallel
    raw = module.raw_env()
    assert isinstance(raw, pettingzoo.AECEnv)
    assert isinstance(aec_to_parallel(raw), module.parallel_env)
    checked = module.env(render_mode="ansi")
    assert isinstance(checked, pettingzoo.AECEnv)
    assert checked.unwrapped.render_mode == "ansi"
    name = module.__name__.rsplit(".", 1)[1]
    assert parallel.metadata == {
        "name": name,
        "render_modes": ["ansi", "rgb_array", "human"],
        "is_parallelizable": True,
        "render_fps": 10,
    }
    assert str(parallel) == str(checked) == name
    assert module.__doc__.count("## ") >= 8 and "origin" in module.__doc__


def test_passive_dynamics_and_positions_are_copies():
    env = rooms_foraging_v0.parallel_env(n_agents=2)
    env.reset(seed=0)
    passive = env.unwrapped.passive_dynamics()
    assert passive.shape == (519, 519)
    passive.data[:] = 0
    assert env.unwrapped.passive_dynamics().sum() == pytest.approx(519)
    positions = env.unwrapped.positions
    assert positions == {"forager_0": 202, "forager_1": 202}
    positions["forager_0"] = 0
    assert env.unwrapped.positions["forager_0"] == 202
    assert env.layout.move_table.shape == (519, 5)


# ------------------------------------------------------------------------ rendering
def test_ansi_corridor_exact():
    env = corridor_v0.parallel_env(n_states=6, n_agents=2, render_mode="ansi")
    env.reset(seed=0)
    assert env.render() == "@....."
    env.step({"forager_0": 4, "forager_1": 0})
    assert env.render() == "10...."
    env.step({"forager_0": 4, "forager_1": 3})
    assert env.render("ignored positional, as RLlib passes") == "1.0..."


def test_ansi_grid_marks_walls_doors_rewards_and_foragers():
    env = grid_foraging_v0.parallel_env(layout=GRID_MAP, n_agents=3, render_mode="ansi")
    env.reset(seed=0)
    lines = env.render().split("\n")
    assert [line[3] for line in lines] == ["#", "D", "#"]
    assert (lines[0][0], lines[0][8], lines[2][8]) == ("0", "1", "2")
    rewarded = set().union(*(set(s.tolist()) for s in env.goal_states.values()))
    under_foragers = rewarded & set(env.positions.values())
    assert sum(line.count("*") for line in lines) == len(rewarded - under_foragers)
    for state in rewarded - under_foragers:
        row, col = env.layout.cell_of(state)
        assert lines[row][col] == "*"


def test_rgb_array_is_a_uint8_image_with_cells_of_8_pixels():
    env = grid_foraging_v0.parallel_env(layout=GRID_MAP, render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (3 * 8, 9 * 8, 3) and image.dtype == np.uint8
    assert image[1, 3 * 8 + 1].tolist() == [64, 64, 64]  # wall at (0, 3)
    assert image[4, 4].tolist() == [31, 119, 180]  # forager 0 at (0, 0)


def test_human_prints_and_returns_none(capsys):
    env = corridor_v0.parallel_env(n_states=4, render_mode="human")
    env.reset(seed=0)
    assert env.render() is None
    env.step({"forager_0": 4})
    # reset and step draw their own frames in human mode, as Gymnasium environments do
    assert capsys.readouterr().out == "0...\n\n0...\n\n.0..\n\n"


def test_render_without_a_mode_warns_and_returns_none():
    env = corridor_v0.parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


_ROLLOUT_SCRIPT = """
import json, sys
import numpy as np
from envs import rooms_foraging_v0
env = rooms_foraging_v0.parallel_env(n_rooms=4, room_size=3, n_agents=3, max_cycles=600)
env.reset(seed=11)
rng = np.random.default_rng(0)
trace = []
while env.agents:
    actions = dict(zip(env.agents, rng.integers(5, size=3).tolist()))
    _, rewards, _, _, infos = env.step(actions)
    trace.append([[info["goal_room"], info["goals"]] for info in infos.values()])
    trace.append(sorted(rewards.values()))
trace.append({a: s.tolist() for a, s in env.goal_states.items()})
print(json.dumps(trace))
"""


def test_one_seed_gives_one_goal_sequence_across_processes():
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(envs.__file__).resolve().parent.parent)
    traces = []
    for hash_seed in ("1", "2"):  # string hashing, hence set and dict order, differs
        environment = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONPATH": root}
        result = subprocess.run(
            [sys.executable, "-c", _ROLLOUT_SCRIPT],
            env=environment,
            capture_output=True,
            text=True,
            check=True,
        )
        traces.append(json.loads(result.stdout))
    assert traces[0] == traces[1]
    assert len({room for step in traces[0][:-1:2] for room, _ in step}) > 1  # goals moved
