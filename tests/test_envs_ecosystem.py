"""The environments in the ecosystem's pipelines: PettingZoo's own utilities, then SuperSuit.

PettingZoo's conversions, wrappers and checks come first (SuperSuit is being retired in
their favour), then SuperSuit's ``Box`` observation wrappers on the array observations and
its vector env (``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1``, in process,
``base_class="gymnasium"``) stepping through truncations. Every check runs with warnings
as errors; the one exception is named where it is made. No torch.
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
import supersuit as ss
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import aec_to_parallel, parallel_to_aec

import envs  # noqa: F401  (registers the ids)
from envs import rooms_foraging_v0

N_AGENTS = 3
CYCLES = 20
N_STATES = 29  # 3 rooms of 3 x 3 and 2 doors
SMALL = {"n_rooms": 3, "room_size": 3, "n_agents": N_AGENTS, "max_cycles": CYCLES}
START = 10  # room 0's centre, (1, 1): after the 9 states of row 0


def small(**extra) -> pettingzoo.ParallelEnv:
    return rooms_foraging_v0.parallel_env(**{**SMALL, **extra})


@pytest.fixture(autouse=True)
def warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def random_steps(env, steps: int, seed: int = 0):
    """The observations of ``steps`` random steps (reset with ``seed``), live agents only."""
    observations, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    record = [observations]
    for _ in range(steps):
        moves = rng.integers(5, size=len(env.agents)).tolist()
        observations, *_ = env.step(dict(zip(env.agents, moves, strict=True)))
        record.append(observations)
    return record


# ------------------------------------------------------------------ PettingZoo itself
@pytest.mark.parametrize("observation", ["index", "coords", "onehot"])
def test_parallel_api_test_passes_with_no_warning(observation):
    parallel_api_test(small(observation=observation), num_cycles=2 * CYCLES)


def test_aec_api_test_passes_with_arrays_for_observations():
    # The only warning left: an observation of state 0 (the top-left cell) is all zeros.
    warnings.filterwarnings("ignore", "Observation numpy array is all zeros", UserWarning)
    api_test(rooms_foraging_v0.env(**SMALL), num_cycles=2 * CYCLES)


def test_conversions_round_trip_and_aec_play_gives_the_parallel_observations():
    parallel = small()
    assert aec_to_parallel(parallel_to_aec(parallel)) is parallel  # PettingZoo unwraps
    aec = pettingzoo.make("aec", "mlmdp/rooms_foraging-v0", **SMALL)
    through = aec_to_parallel(aec)  # AEC (order-enforcing, action-checked) -> parallel
    assert through.metadata["id"] == "mlmdp/rooms_foraging-v0"
    parallel_api_test(through, num_cycles=CYCLES)
    assert data_equivalence(random_steps(through, CYCLES - 1), random_steps(small(), CYCLES - 1))
    aec.reset(seed=0)
    for agent in aec.agent_iter(max_iter=2 * N_AGENTS):
        observation, reward, terminated, truncated, _ = aec.last()
        assert observation.shape == () and observation.dtype == np.int64
        assert aec.observe(agent) is observation  # read-only, shared: no copy needed
        aec.step(None if terminated or truncated else 4)


def test_pettingzoo_wrappers_order_bounds_multi_episode_and_a_user_wrapper():
    checked = wrappers.AssertOutOfBoundsWrapper(
        wrappers.OrderEnforcingWrapper(rooms_foraging_v0.raw_env(**SMALL))
    )
    with pytest.raises(AttributeError, match="before reset"):
        checked.step(0)
    checked.reset(seed=0)
    with pytest.raises(AssertionError, match="action space"):
        checked.step(7)

    class ScaledRewards(wrappers.BaseParallelWrapper):
        def step(self, actions):
            observations, rewards, terminations, truncations, infos = super().step(actions)
            return (
                observations,
                {a: 10 * r for a, r in rewards.items()},
                terminations,
                truncations,
                infos,
            )

    parallel_api_test(ScaledRewards(small()), num_cycles=CYCLES)

    episodes = wrappers.MultiEpisodeParallelEnv(small(), num_episodes=3)
    episodes.reset(seed=0)
    steps = 0
    while episodes.agents:
        episodes.step(dict.fromkeys(episodes.agents, 1))
        steps += 1
    assert steps == 3 * CYCLES  # three episodes of 20 cycles, one after the other


def test_gymnasium_space_utilities_read_the_index_space():
    space = small().observation_space("forager_0")
    observations, _ = small().reset(seed=0)
    flat = gymnasium.spaces.flatten(space, observations["forager_0"])
    assert gymnasium.spaces.flatdim(space) == 1 and flat.tolist() == [START]
    assert gymnasium.spaces.flatten_space(space).shape == (1,)


# ------------------------------------------------------------------ SuperSuit wrappers
def run_wrapped(env, steps: int = CYCLES - 1):
    """Step ``env`` within one episode; every observation lies in its wrapped space."""
    for observations in random_steps(env, steps):
        assert set(observations) == set(env.possible_agents)
        for agent, observation in observations.items():
            space = env.observation_space(agent)
            assert isinstance(observation, np.ndarray) and space.contains(observation)
            assert observation.dtype == space.dtype and observation.shape == space.shape
    return observations


@pytest.mark.parametrize(
    ("wrap", "shape", "dtype"),
    [
        (lambda env: ss.dtype_v0(env, np.float32), (), np.float32),
        (ss.flatten_v0, (1,), np.int64),
        # black_death_v3 of SuperSuit <= 3.11 never ends an episode that is only truncated
        # (fixed upstream, SuperSuit pull request 265): run_wrapped stays within one.
        (ss.black_death_v3, (), np.int64),
        # wrappers written for observations of 1-D or more: after flatten_v0
        (lambda env: ss.pad_observations_v0(ss.flatten_v0(env)), (1,), np.int64),
        (
            lambda env: ss.normalize_obs_v0(ss.dtype_v0(ss.flatten_v0(env), np.float32)),
            (1,),
            np.float32,
        ),
        (lambda env: ss.frame_stack_v1(ss.flatten_v0(env), 3), (3,), np.int64),
        (lambda env: ss.agent_indicator_v0(ss.flatten_v0(env)), (1 + N_AGENTS,), np.int64),
    ],
    ids=["dtype", "flatten", "black_death", "pad", "normalize", "frame_stack", "indicator"],
)
def test_supersuit_box_wrappers_on_the_index_observation(wrap, shape, dtype):
    env = wrap(small())
    space = env.observation_space("forager_0")
    assert isinstance(space, gymnasium.spaces.Box)
    assert space.shape == shape and space.dtype == dtype
    run_wrapped(env)


def test_normalised_index_is_the_state_over_the_last_state():
    env = ss.normalize_obs_v0(ss.dtype_v0(ss.flatten_v0(small()), np.float32))
    observations, _ = env.reset(seed=0)
    assert observations["forager_0"].tolist() == pytest.approx([START / (N_STATES - 1)])


@pytest.mark.parametrize("observation", ["coords", "onehot"])
def test_supersuit_box_wrappers_on_the_vector_observations(observation):
    env = ss.normalize_obs_v0(ss.pad_observations_v0(small(observation=observation)))
    last = run_wrapped(env)
    assert all(0.0 <= value.min() and value.max() <= 1.0 for value in last.values())


# --------------------------------------------------------------- SuperSuit vector env
@pytest.mark.parametrize(
    ("observation", "wrap", "single_shape"),
    [
        ("index", lambda env: env, ()),
        (
            "index",
            lambda env: ss.normalize_obs_v0(ss.dtype_v0(ss.flatten_v0(env), np.float32)),
            (1,),
        ),
        ("onehot", lambda env: env, (N_STATES,)),
    ],
    ids=["index", "index normalised", "onehot"],
)
def test_supersuit_vector_env_steps_through_truncations(observation, wrap, single_shape):
    copies = 2
    vec = ss.pettingzoo_env_to_vec_env_v1(wrap(small(observation=observation)))
    vec = ss.concat_vec_envs_v1(vec, copies, num_cpus=0, base_class="gymnasium")
    n = copies * N_AGENTS
    observations, _ = vec.reset(seed=0)
    assert observations.shape == (n, *single_shape)
    rng = np.random.default_rng(0)
    truncated = 0
    for _ in range(2 * CYCLES + 5):
        observations, rewards, terminations, truncations, _ = vec.step(rng.integers(5, size=n))
        assert observations.shape == (n, *single_shape) and rewards.shape == (n,)
        assert not terminations.any()
        truncated += int(truncations.sum())
    assert truncated == 2 * n  # every forager of every copy, at steps 20 and 40
    if observation == "index" and single_shape == ():
        assert observations.dtype == np.int64
        assert ((0 <= observations) & (observations < N_STATES)).all()
    vec.close()
