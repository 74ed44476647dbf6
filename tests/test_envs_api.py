"""PettingZoo's own checks, and ours, on every environment with 1 and 3 foragers.

Every layout here is non-square (corridors are 1 x n, the rooms corridor 3 x 15, the grid
map 3 x 9). PettingZoo's checks run with UserWarnings turned into errors, except one
warning that the spaces imply: an observation of state 0 (``"index"``) or of the top-left
cell (``"coords"``) is all zeros. Every observation is a numpy array (no "Observation is
not a NumPy array"); the ecosystem pipelines are in test_envs_ecosystem.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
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
                assert type(value) is np.ndarray and value.shape == () and value == state
                assert not value.flags.writeable  # shared per state, like an np.int64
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
    space = env.observation_space("forager_0")
    assert space == gymnasium.spaces.Box(0, 518, shape=(), dtype=np.int64)
    assert int(space.high) + 1 == env.layout.n_states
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


def test_index_observations_work_as_ints_and_are_read_only():
    env = rooms_foraging_v0.parallel_env(n_agents=2)
    observations, _ = env.reset(seed=0)
    obs = observations["forager_0"]
    q = np.zeros((env.layout.n_states, 5))
    assert q[obs].shape == (5,) and int(obs) == 202 and list(range(519))[obs] == 202
    assert gymnasium.spaces.Discrete(519).contains(obs)
    assert {int(obs): 1} == {202: 1}
    # both foragers are on the start state: one shared array, which cannot be changed
    assert observations["forager_1"] is obs
    with pytest.raises(ValueError, match="read-only"):
        obs += 1
    assert int(env.step({"forager_0": 0, "forager_1": 0})[0]["forager_0"]) == 202
    writable = obs.copy()
    writable += 1
    assert int(writable) == 203


@pytest.mark.parametrize("observation", ["coords", "onehot"])
def test_box_observations_are_fresh_writable_arrays(observation):
    env = rooms_foraging_v0.parallel_env(n_agents=2, observation=observation)
    observations, _ = env.reset(seed=0)
    first, second = observations.values()
    assert first is not second and first.flags.writeable
    first[...] = 7
    assert not (env.step({"forager_0": 0, "forager_1": 0})[0]["forager_0"] == 7).any()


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
    assert aec.metadata["id"] == env_id and aec.metadata["version"] == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        import importlib

        importlib.reload(envs)  # registering again does not warn


@pytest.mark.parametrize("module", [corridor_v0, rooms_foraging_v0, grid_foraging_v0])
def test_registered_specs_hold_the_defaults(module):
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(module.parallel_env).parameters.items()
    }
    env_id = module.parallel_env.metadata["id"]
    for env_type, factory in [("parallel", "parallel_env"), ("aec", "env")]:
        spec = pettingzoo.spec(env_type, env_id)
        assert spec.entry_point == f"{module.__name__}:{factory}"
        assert spec.version == 0 and spec.namespace == "mlmdp"
        assert spec.max_cycles == defaults["max_cycles"] is not None
        assert {**spec.kwargs, "max_cycles": spec.max_cycles} == defaults
    made = pettingzoo.make("parallel", env_id)
    assert made.max_cycles == defaults["max_cycles"]
    assert made.spec == pettingzoo.spec("parallel", env_id)


def test_a_made_env_names_its_id_version_and_arguments_in_its_spec():
    env = pettingzoo.make("parallel", "mlmdp/rooms_foraging-v0", n_agents=3, max_cycles=9)
    spec = env.spec
    assert (spec.id, spec.name, spec.version) == ("mlmdp/rooms_foraging-v0", "rooms_foraging", 0)
    assert spec.max_cycles == 9 and spec.kwargs["n_agents"] == 3
    again = pettingzoo.make("parallel", spec)  # the spec makes a like environment
    assert (again.n_agents, again.max_cycles, again.spec) == (3, 9, spec)
    direct = grid_foraging_v0.parallel_env(layout=GRID_MAP, observation="onehot")
    assert direct.spec.id == "mlmdp/grid_foraging-v0"
    assert direct.spec.kwargs["layout"] == direct.layout.text  # the map, as plain data
    assert pettingzoo.make("parallel", direct.spec).layout == direct.layout
    assert pettingzoo.make("aec", "mlmdp/corridor-v0").unwrapped.spec.id == "mlmdp/corridor-v0"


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
        "id": "mlmdp/" + name.replace("_v0", "-v0"),
        "version": 0,
    }
    assert raw.metadata["id"] == checked.metadata["id"] == parallel.metadata["id"]
    assert checked.metadata["version"] == 0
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
