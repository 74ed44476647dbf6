"""Golden trajectories: the envs' behaviour is pinned bit for bit across speed-ups.

Each case steps an env for 2,000 steps from ``reset(seed=7)`` with actions drawn from
``default_rng(8)``, every 7th step given as ``np.int64`` values (the checked path) and the
rest as Python ints (the fast path), resetting without a seed whenever the episode is
truncated. The digest covers, per step, the five returned dicts (with each value's type),
and for the foraging envs ``goal_rooms``, ``goal_states`` and ``positions``. The digests
were computed with the code before the step was sped up (issue 13); a change of any of
them is a change of behaviour (or of numpy's ``Generator`` streams).
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from envs import corridor_v0, grid_foraging_v0, rooms_foraging_v0

STEPS = 2_000


def _canon(value):
    """A plain, type-tagged form of ``value`` for hashing.

    A 0-d array (the ``"index"`` observation, an ``np.int64`` scalar when the digests were
    computed) is hashed as its scalar, so the digests still pin the values; that it is a
    read-only 0-d int64 array is checked in ``trajectory_digest`` and in test_envs_api.
    """
    if isinstance(value, dict):
        return tuple((key, _canon(item)) for key, item in value.items())
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, np.ndarray):
        return ("ndarray", str(value.dtype), value.shape, value.tolist())
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return (type(value).__name__, value.item())
    return (type(value).__name__, value)


def _is_index_array(obs) -> bool:
    return (
        type(obs) is np.ndarray
        and obs.shape == ()
        and obs.dtype == np.int64
        and not obs.flags.writeable
    )


def trajectory_digest(env, steps: int = STEPS, seed: int = 7) -> str:
    records = []
    observations, infos = env.reset(seed=seed)
    records.append(("reset", _canon(observations), _canon(infos)))
    rng = np.random.default_rng(seed + 1)
    foraging = hasattr(env, "goal_rooms")
    for step in range(steps):
        if not env.agents:
            observations, infos = env.reset()
            records.append(("reset", _canon(observations), _canon(infos)))
            continue
        row = rng.integers(5, size=len(env.agents)).tolist()
        if step % 7 == 3:
            actions = {agent: np.int64(value) for agent, value in zip(env.agents, row, strict=True)}
        else:
            actions = dict(zip(env.agents, row, strict=True))
        step = env.step(actions)
        if env.unwrapped.observation == "index":
            assert all(_is_index_array(obs) for obs in step[0].values())
        record = tuple(_canon(part) for part in step)
        if foraging:
            record += (_canon(env.goal_rooms), _canon(env.goal_states), _canon(env.positions))
        records.append(record)
    return hashlib.sha256(repr(records).encode()).hexdigest()


CASES = {
    "rooms 1 independent": (
        lambda: rooms_foraging_v0.parallel_env(n_agents=1, max_cycles=700),
        "09edae04f394297f6ce95b7c5e23a392c289618417d850dc0b6cbe8b4bd7915b",
    ),
    "rooms 4 independent": (
        lambda: rooms_foraging_v0.parallel_env(n_agents=4, max_cycles=700),
        "517fc6aaa21d74c7d10a67c7236957163b0246d2a674e977cf682458e91439b3",
    ),
    "rooms 4 shared": (
        lambda: rooms_foraging_v0.parallel_env(n_agents=4, goal_mode="shared", max_cycles=700),
        "67c5d6326718b00dce3cffd2d296cdbd1d992ea9a95dd77fe2d938c449a3ba91",
    ),
    "small rooms 1 independent": (
        lambda: rooms_foraging_v0.parallel_env(
            n_rooms=3, room_size=3, n_agents=1, reward_fraction=0.4, max_cycles=500
        ),
        "b516170bf709ccd593c2fad92276dd27fbf9b4e3a5dcc5f1e940b658aa45796e",
    ),
    "small rooms 4 independent": (
        lambda: rooms_foraging_v0.parallel_env(
            n_rooms=3, room_size=3, n_agents=4, reward_fraction=0.4, max_cycles=500
        ),
        "ba6792a8a64d1e75304f8efd4b12495d07672d59d1505eb368f9ead9d209f8af",
    ),
    "small rooms 4 shared": (
        lambda: rooms_foraging_v0.parallel_env(
            n_rooms=3,
            room_size=3,
            n_agents=4,
            goal_mode="shared",
            reward_fraction=0.4,
            max_cycles=500,
        ),
        "50a969dfb94ba6c6dcb795bec02b419e11805fcb7913aca54dff4bd804aa59bd",
    ),
    "grid 3 coords": (
        lambda: grid_foraging_v0.parallel_env(n_agents=3, observation="coords", max_cycles=900),
        "036eb934219e82d6c00039f64becdf73a764f635dc2299d34ab1792107133e11",
    ),
    "corridor 2": (
        lambda: corridor_v0.parallel_env(n_agents=2, max_cycles=400),
        "2daf6c821e58e677574c514e23128338a3d847b9a746da9b1872f491df0a0dc6",
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_trajectory_matches_the_golden_digest(name):
    make, digest = CASES[name]
    assert trajectory_digest(make()) == digest


@pytest.mark.parametrize("goal_mode", ["independent", "shared"])
def test_returned_dicts_are_fresh_and_mutating_them_changes_nothing(goal_mode):
    """The step builds its constant dicts and infos from templates: the caller's copies."""
    make = lambda: rooms_foraging_v0.parallel_env(  # noqa: E731
        n_rooms=3, room_size=3, n_agents=2, goal_mode=goal_mode, reward_fraction=0.4
    )
    clean, dirty = make(), make()
    for env in (clean, dirty):
        env.reset(seed=5)
    rng = np.random.default_rng(6)
    previous = None
    for _ in range(300):
        actions = dict(zip(clean.agents, rng.integers(5, size=2).tolist(), strict=True))
        expected = clean.step(actions)
        got = dirty.step(actions)
        assert got == expected
        if previous is not None:
            assert all(now is not before for now, before in zip(got, previous, strict=True))
            assert all(got[4][a] is not previous[4][a] for a in got[4])
        assert got[4]["forager_0"] is not got[4]["forager_1"]
        for part in got[:4]:
            for agent in part:
                part[agent] = "spoiled"
        for info in got[4].values():
            info["room"] = info["goals"] = "spoiled"
            info["extra"] = 1
        previous = got


@pytest.mark.parametrize("name", ["rooms 4 independent", "small rooms 4 shared", "corridor 2"])
def test_the_checked_path_alone_gives_the_same_trajectory(name):
    """With an empty fast table (as on other Pythons) every step takes the checked path."""
    make, digest = CASES[name]
    env = make()
    env.unwrapped._fast_moves = [{} for _ in env.unwrapped._fast_moves]
    assert trajectory_digest(env) == digest
