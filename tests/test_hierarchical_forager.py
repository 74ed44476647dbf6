"""HierarchicalForager: valid moves, experience, input checks, seeding, the passive walk, growth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from library_fixtures import (
    SMALL_CONFIG,
    corridor_env,
    env_tables,
    rooms_env,
    run_loop,
)

from mlmdp_marl.agents import ForagerConfig, HierarchicalForager, split_settings
from mlmdp_marl.agents.hierarchical import CONDITIONS
from mlmdp_marl.experience import Experience
from mlmdp_marl.experiments.episodes import FLAT_KINDS, make_foragers, play_foragers
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary


def grown_library(config=SMALL_CONFIG, steps=120, seed=1):
    env = rooms_env(n_agents=2)
    foragers, libraries = make_foragers("online", env, seed, config=config)
    observations, _ = env.reset(seed=seed)
    run_loop(env, foragers, libraries, observations, steps)
    return env, libraries["forager_0"]


@pytest.fixture(scope="module")
def grown():
    return grown_library()


# ----------------------------------------------------------------------------- contract
@pytest.mark.parametrize("condition", CONDITIONS)
@pytest.mark.parametrize("form", ["weights", "mixture"])
def test_actions_are_valid_and_follow_the_passive_support(condition, form) -> None:
    env = rooms_env(n_agents=3)
    config, behaviour = split_settings({"genesis_factors": (3, 2), "hierarchy": form})
    foragers, libraries = make_foragers(condition, env, 5, config=config, forager_config=behaviour)
    passive, moves, agents = env_tables(env)
    observations, _ = env.reset(seed=5)
    positions = {a: int(observations[a]) for a in agents}
    log, _ = run_loop(env, foragers, libraries, observations, 150)
    for actions, next_states, _ in log:
        for agent, action, nxt in zip(agents, actions, next_states, strict=True):
            assert isinstance(action, int) and 0 <= action < 5
            s = positions[agent]
            assert moves[s, action] == nxt  # the env moved where the forager aimed
            assert passive[s, nxt] > 0  # inside the passive support
            positions[agent] = nxt
    assert all(
        isinstance(f.act(np.int64(0), libraries[a].view()), int) for a, f in foragers.items()
    )
    library = libraries[agents[0]]
    layers = 1 if condition in FLAT_KINDS else 3  # explore and passive get flat libraries
    assert library.n_seen > 15 and len(library.view().layers) == layers


def test_observe_counts_the_visit_and_returns_the_transition(grown) -> None:
    _, library = grown
    view = library.view()
    forager = HierarchicalForager("forager_0", 39, rng=0)
    action = forager.act(np.int64(13), view)
    experience = forager.observe(np.int64(13), action, 1.0, np.int64(14), view)
    assert experience == Experience(13, 14, 1.0)
    assert isinstance(experience.state, int) and isinstance(experience.reward, float)
    assert forager.counts[14] == 1 and forager.counts.sum() == 1
    forager.observe(14, 0, 0, np.array(14), view)  # python int and 0-d array observations
    assert forager.counts[14] == 2


BAD_OBSERVATIONS = [
    (3.0, TypeError),
    ("3", TypeError),
    (None, TypeError),
    (np.array([3]), TypeError),
    (np.array(3.0), TypeError),
    (True, TypeError),
    (np.bool_(True), TypeError),
    (np.float64(3), TypeError),
    (-1, ValueError),
    (39, ValueError),
    (np.int64(10**6), ValueError),
]


@pytest.mark.parametrize(("observation", "error"), BAD_OBSERVATIONS)
def test_bad_observations_are_rejected_by_name(grown, observation, error) -> None:
    _, library = grown
    view = library.view()
    forager = HierarchicalForager("forager_0", 39, rng=0)
    with pytest.raises(error, match="observation"):
        forager.act(observation, view)
    with pytest.raises(error, match="observation"):
        forager.observe(observation, 0, 0.0, 13, view)
    with pytest.raises(error, match="observation_next"):
        forager.observe(13, 0, 0.0, observation, view)
    assert forager.counts.sum() == 0  # nothing was counted


@pytest.mark.parametrize(
    ("kwargs", "error", "word"),
    [
        ({"agent_id": "forager_0", "n_states": 0}, ValueError, "n_states"),
        ({"agent_id": "forager_0", "n_states": 3.0}, ValueError, "n_states"),
        ({"agent_id": "forager_0", "n_states": True}, ValueError, "n_states"),
        ({"agent_id": "forager_0", "n_states": 39, "condition": "greedy"}, ValueError, "condition"),
        ({"agent_id": "forager_0", "n_states": 39, "rng": "seed"}, TypeError, "rng"),
        ({"agent_id": "forager_0", "n_states": 39, "rng": -1}, ValueError, "rng"),
        (
            {"agent_id": "forager_0", "n_states": 39, "config": {"novelty_sharpness": 1.0}},
            TypeError,
            "ForagerConfig",
        ),
    ],
)
def test_constructor_checks_its_arguments(kwargs, error, word) -> None:
    agent_id = kwargs.pop("agent_id")
    n_states = kwargs.pop("n_states")
    with pytest.raises(error, match=word):
        HierarchicalForager(agent_id, n_states, **kwargs)


def test_act_without_a_view_is_a_type_error() -> None:
    forager = HierarchicalForager("forager_0", 39, rng=0)
    with pytest.raises(TypeError, match="view"):
        forager.act(13, None)


# ----------------------------------------------------------------------------- seeding
def trajectory(seed, condition="online", steps=200, config=SMALL_CONFIG):
    env = rooms_env(n_agents=2)
    foragers, libraries = make_foragers(condition, env, seed, config=config)
    observations, _ = env.reset(seed=seed)
    log, _ = run_loop(env, foragers, libraries, observations, steps)
    return log, libraries["forager_0"]


@pytest.mark.parametrize("condition", ["online", "explore", "passive"])
def test_same_seed_same_trajectory(condition) -> None:
    first, library_a = trajectory(9, condition)
    second, library_b = trajectory(9, condition)
    other, _ = trajectory(10, condition)
    assert first == second
    assert first != other
    np.testing.assert_array_equal(library_a.seen_states, library_b.seen_states)
    assert library_a.version == library_b.version


def test_generator_or_seed_give_the_same_forager(grown) -> None:
    _, library = grown
    view = library.view()
    a = HierarchicalForager("forager_0", 39, rng=4)
    b = HierarchicalForager("forager_0", 39, rng=np.random.default_rng(4))
    assert [a.act(13, view) for _ in range(50)] == [b.act(13, view) for _ in range(50)]


def test_play_foragers_is_reproducible() -> None:
    results = []
    for _ in range(2):
        env = rooms_env(n_agents=2)
        foragers, libraries = make_foragers("online", env, 3, config=SMALL_CONFIG)
        result = play_foragers(env, foragers, libraries, seed=3, steps=200, checkpoints=[100, 200])
        results.append((result, libraries["forager_0"].view().shared_counts.copy()))
    (a, counts_a), (b, counts_b) = results
    assert a == b
    np.testing.assert_array_equal(counts_a, counts_b)


# ----------------------------------------------------------------------------- passive walk
def test_passive_condition_reproduces_the_random_walk(grown) -> None:
    env, library = grown
    view = library.view()
    passive, moves, _ = env_tables(env)
    forager = HierarchicalForager("forager_0", 39, condition="passive", rng=7)
    n = 20000
    for state in (13, 0, 24):  # room centre (5 moves), a corner (3), a door (3)
        lo, hi = passive.indptr[state], passive.indptr[state + 1]
        support, probs = passive.indices[lo:hi], passive.data[lo:hi]
        drawn = np.array([moves[state, forager.act(state, view)] for _ in range(n)])
        assert set(drawn.tolist()) <= set(support.tolist())
        for target, p in zip(support, probs, strict=True):
            freq = np.mean(drawn == target)
            se = math.sqrt(p * (1 - p) / n)
            assert abs(freq - p) < 4 * se, (state, target, freq, p)


def test_passive_condition_ignores_the_library(grown) -> None:
    _, library = grown
    passive, moves, _ = env_tables(rooms_env())
    empty = SharedTaskLibrary(passive, moves, SMALL_CONFIG, agents=["forager_0"]).view()
    a = HierarchicalForager("forager_0", 39, condition="passive", rng=3)
    b = HierarchicalForager("forager_0", 39, condition="passive", rng=3)
    states = np.random.default_rng(0).integers(0, 39, 300)
    assert [a.act(s, empty) for s in states] == [b.act(s, library.view()) for s in states]


def test_exploring_forager_covers_more_than_the_passive_walk() -> None:
    reached = {}
    for condition in ("passive", "explore"):
        env = rooms_env(n_agents=1, n_rooms=6, room_size=5)
        foragers, libraries = make_foragers(
            condition, env, 2, config=OnlineConfig(genesis_factors=(25, 5))
        )
        result = play_foragers(env, foragers, libraries, seed=2, steps=400, checkpoints=[400])
        reached[condition] = result.distinct_states["forager_0"]
    assert reached["explore"] > 1.5 * reached["passive"], reached
    print(f"[6 rooms, 400 steps] distinct states reached: {reached}")


# ----------------------------------------------------------------------------- growth
def test_subtasks_grow_with_steps_on_the_corridor() -> None:
    """Genesis with k = 4 at every layer; more subtasks at 1000 steps than at 250."""
    env = corridor_env(n_states=200)
    config = OnlineConfig(genesis_factors=(4, 4, 4), subtask_partition="voronoi")
    behaviour = ForagerConfig(novelty_form="count", novelty_sharpness=3.0)  # slower coverage
    foragers, libraries = make_foragers("online", env, 0, config=config, forager_config=behaviour)
    library = libraries["forager_0"]
    observations, _ = env.reset(seed=0)
    counts, done = {}, 0
    for stop in (250, 1000):
        _, observations = run_loop(env, foragers, libraries, observations, stop - done)
        done = stop
        counts[stop] = (library.n_seen, library.n_subtasks(0), library.n_subtasks(1))
        assert library.n_subtasks(0) == library.n_seen // 4
        assert library.n_subtasks(1) == library.n_subtasks(0) // 4
    assert counts[1000][1] > counts[250][1] >= 2, counts
    assert counts[1000][0] > counts[250][0]
    view = library.view()
    assert len(view.layers) >= 3
    assert view.layers[1].n_interior == view.factors[0].n_subtasks
    assert set(library.subtask_creators(0)) == {"forager_0"}
    print(f"[corridor k=4] (seen, N_t^0, N_t^1) at 250 / 1000 steps: {counts}")


def test_a_held_instruction_stays_until_its_layer_one_state_is_reached(grown) -> None:
    """hold_instruction (an ablation): the higher layers' factor is kept across
    recompositions while the forager is not in the layer-1 state it points to (the argmax of
    u^1, recorded with it) at the same view; reached, or on another view, it is recomputed."""
    from mlmdp_marl.agents.hierarchical import kernel_inputs, recompose

    _, library = grown
    view = library.view()
    assert len(view.layers) >= 2 and view.n_subtasks(0) >= 2
    occupancy = kernel_inputs(view)[0][0]
    plain = HierarchicalForager("forager_0", 39, rng=1)
    recompose(view, [plain], [13])
    assert plain._held is None  # the default never holds
    kept = recomputed = 0
    for state in view.layers[0].states.tolist():
        forager = HierarchicalForager(
            "forager_0", 39, config=ForagerConfig(hold_instruction=True), rng=1
        )
        recompose(view, [forager], [state])
        first = forager._held
        assert first[0] == view.version
        forager.counts[state] += 7.0  # the counts move between recompositions
        recompose(view, [forager], [state])
        position = int(np.argmax(occupancy[view.local_index[state]]))
        if position != first[1]:
            assert forager._held is first
            kept += 1
        else:
            assert forager._held is not first
            recomputed += 1
    assert kept and recomputed  # both cases occur on this library
