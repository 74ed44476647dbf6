"""Bad input: a ValueError that names the agent and the value, and nothing changes."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

from envs import corridor_v0, grid_foraging_v0, rooms_foraging_v0

FACTORIES = {
    "corridor": lambda: corridor_v0.parallel_env(n_states=9, n_agents=3),
    "rooms": lambda: rooms_foraging_v0.parallel_env(n_rooms=3, room_size=3, n_agents=3),
    "rooms-shared": lambda: rooms_foraging_v0.parallel_env(
        n_rooms=3, room_size=3, n_agents=3, goal_mode="shared"
    ),
    "grid": lambda: grid_foraging_v0.parallel_env(n_agents=3),
}
factories = pytest.mark.parametrize("make", list(FACTORIES.values()), ids=list(FACTORIES))

BAD_ACTIONS = [7, 5, -1, 2.5, 2.0, None, "left", float("nan"), np.nan, True, np.float64(1.0)]
BAD_IDS = ["7", "5", "-1", "2.5", "2.0", "None", "str", "nan", "np.nan", "bool", "np.float64"]


def snapshot(env) -> dict:
    """Everything that must survive a rejected step."""
    record = {
        "state": env.state(),
        "positions": env.positions,
        "agents": list(env.agents),
        "rng": copy.deepcopy(env.np_random.bit_generator.state),
    }
    if hasattr(env, "goal_states"):
        record["goal_states"] = env.goal_states
        record["goal_rooms"] = env.goal_rooms
    return record


def walked(env, n_steps: int = 30):
    rng = np.random.default_rng(5)
    for _ in range(n_steps):
        env.step(dict(zip(env.agents, rng.integers(5, size=3).tolist(), strict=True)))
    return env


def assert_unchanged(env, before, twin):
    after = snapshot(env)
    assert data_equivalence(before, after)
    # and the future is the one of a twin that never saw the bad call
    rng = np.random.default_rng(11)
    for _ in range(200):
        actions = dict(zip(env.agents, rng.integers(5, size=3).tolist(), strict=True))
        assert data_equivalence(env.step(actions), twin.step(actions))


@factories
def test_step_before_reset(make):
    env = make()
    with pytest.raises(ValueError, match=r"step\(\) was called before reset\(\)"):
        env.step({"forager_0": 0, "forager_1": 0, "forager_2": 0})
    with pytest.raises(ValueError, match="before reset"):
        env.state()


@factories
@pytest.mark.parametrize("bad", BAD_ACTIONS, ids=BAD_IDS)
def test_an_action_outside_the_space_changes_nothing(make, bad):
    env, twin = make(), make()
    env.reset(seed=4)
    twin.reset(seed=4)
    walked(env), walked(twin)
    before = snapshot(env)
    actions = {"forager_0": 1, "forager_1": bad, "forager_2": 2}
    with pytest.raises(ValueError) as error:
        env.step(actions)
    message = str(error.value)
    assert "'forager_1'" in message and repr(bad) in message
    assert_unchanged(env, before, twin)


@factories
def test_an_unknown_agent_changes_nothing(make):
    env, twin = make(), make()
    env.reset(seed=4)
    twin.reset(seed=4)
    before = snapshot(env)
    actions = {"forager_0": 1, "forager_1": 1, "forager_2": 2, "forager_9": 3}
    with pytest.raises(ValueError, match=r"unknown agent 'forager_9' with action 3"):
        env.step(actions)
    assert_unchanged(env, before, twin)


@factories
def test_a_missing_live_agent_changes_nothing(make):
    env, twin = make(), make()
    env.reset(seed=4)
    twin.reset(seed=4)
    before = snapshot(env)
    with pytest.raises(ValueError, match=r"missing live agent 'forager_2'"):
        env.step({"forager_0": 1, "forager_1": 1})
    with pytest.raises(ValueError, match=r"missing live agent 'forager_1'"):
        env.step({"forager_0": 1, "forager_2": 1, "forager_7": 0})
    with pytest.raises(ValueError, match="must be a dict"):
        env.step([1, 1, 1])
    assert_unchanged(env, before, twin)


@factories
def test_numpy_integer_actions_are_accepted(make):
    env, twin = make(), make()
    env.reset(seed=4)
    twin.reset(seed=4)
    numpy_actions = {"forager_0": np.int32(4), "forager_1": np.int64(2), "forager_2": np.uint8(3)}
    plain_actions = {"forager_0": 4, "forager_1": 2, "forager_2": 3}
    assert data_equivalence(env.step(numpy_actions), twin.step(plain_actions))
    zero_d = {agent: np.array(action) for agent, action in plain_actions.items()}
    assert data_equivalence(env.step(zero_d), twin.step(plain_actions))


def test_aec_env_rejects_a_bad_action_at_once():
    env = rooms_foraging_v0.env(n_rooms=3, room_size=3, n_agents=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"'forager_0'.*7"):
        env.step(7)
    env.step(1)
    with pytest.raises(ValueError, match=r"'forager_1'.*'left'"):
        env.step("left")
    assert env.agent_selection == "forager_1"
    env.step(np.int64(2))
    assert env.agent_selection == "forager_0"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_agents": 0}, "n_agents must be a positive int, got 0"),
        ({"n_agents": 2.0}, "n_agents must be a positive int, got 2.0"),
        ({"max_cycles": 0}, "max_cycles must be a positive int, got 0"),
        ({"observation": "pixels"}, "observation must be one of .* got 'pixels'"),
        ({"render_mode": "rgb"}, "render_mode must be None or one of .* got 'rgb'"),
        ({"goal_mode": "team"}, "goal_mode must be one of .* got 'team'"),
        ({"reward_fraction": 0.0}, r"reward_fraction must be in \(0, 1\], got 0.0"),
        ({"reward_fraction": 1.5}, r"reward_fraction must be in \(0, 1\], got 1.5"),
        ({"reward_fraction": 0.01}, "no rewarded cell in room 0"),
        ({"n_rooms": 0}, "n_rooms must be a positive int, got 0"),
        ({"room_size": -2}, "room_size must be a positive int, got -2"),
    ],
)
def test_bad_constructor_arguments_name_the_argument(kwargs, message):
    with pytest.raises(ValueError, match=message):
        rooms_foraging_v0.parallel_env(**kwargs)


def test_bad_layouts():
    with pytest.raises(ValueError, match="neither a map .* nor an existing file"):
        grid_foraging_v0.parallel_env(layout="maps/missing.txt")
    with pytest.raises(ValueError, match=r"unknown character 'x' at line 2, column 1"):
        grid_foraging_v0.parallel_env(layout="..\nx.")
    with pytest.raises(TypeError, match="layout must be"):
        grid_foraging_v0.parallel_env(layout=42)
    with pytest.raises(ValueError, match="n_states must be a positive int"):
        corridor_v0.parallel_env(n_states=0)


def test_layout_from_a_file(tmp_path):
    path = tmp_path / "two_rooms.txt"
    path.write_text("S.D..\n", encoding="utf-8")
    by_path = grid_foraging_v0.parallel_env(layout=path)
    by_name = grid_foraging_v0.parallel_env(layout=str(path))
    assert by_path.layout == by_name.layout and by_path.layout.n_rooms == 2


def test_unknown_agent_spaces_and_bad_seed():
    env = corridor_v0.parallel_env()
    with pytest.raises(ValueError, match="unknown agent 'forager_1'"):
        env.observation_space("forager_1")
    with pytest.raises(ValueError, match="seed must be an int"):
        env.reset(seed=1.5)
    env.reset(seed=np.int64(3))
    with pytest.raises(ValueError, match=r"render\(\) was called before reset"):
        corridor_v0.parallel_env(render_mode="ansi").render()
