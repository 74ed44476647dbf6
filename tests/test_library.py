"""SharedTaskLibrary: genesis, provenance, commit order, bad input, joining, counts and views."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from library_fixtures import (
    SMALL_CONFIG,
    assert_snapshots_equal,
    feed,
    random_walk_stream,
    rooms_env,
    run_loop,
    snapshot,
)

from mlmdp_marl.agents import split_settings
from mlmdp_marl.experience import Experience
from mlmdp_marl.experiments.episodes import make_foragers, play_foragers
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary

AGENTS = ["forager_0", "forager_1", "forager_2"]


def spread_stream(passive, agents, steps, seed):
    """Random walks of the agents from rooms 0, 2 and 3 (so the 39 states are soon all seen)."""
    layout = rooms_env().unwrapped.layout
    starts = [layout.state_of(1, 1), layout.state_of(1, 9), layout.state_of(1, 13)]
    parts = [
        random_walk_stream(passive, [agent], start, steps, seed=seed + index)
        for index, (agent, start) in enumerate(zip(agents, starts, strict=True))
    ]
    return [sum(step, []) for step in zip(*parts, strict=True)]


@pytest.fixture(scope="module")
def stream(tables):
    passive, _, agents = tables
    return spread_stream(passive, agents, 160, seed=11)


def new_library(tables, config=SMALL_CONFIG, agents=AGENTS):
    passive, moves, _ = tables
    return SharedTaskLibrary(passive, moves, config, agents=list(agents))


# --------------------------------------------------- genesis (docs/algorithm.md, section 6.2)
@pytest.mark.parametrize("factors", [(3, 2), (4, 2, 2), (2,)])
def test_genesis_is_count_driven_at_every_layer(tables, stream, factors) -> None:
    config = OnlineConfig(genesis_factors=factors, subtask_partition="voronoi")
    library = new_library(tables, config)
    checked = 0
    for step in stream:
        library.view()
        for agent, experience in step:
            library.record(agent, experience)
        library.commit()
        expected = library.n_seen // factors[0]
        assert library.n_subtasks(0) == expected
        for layer in range(1, len(factors)):
            expected //= factors[layer]
            assert library.n_subtasks(layer) == expected, (layer, library.n_seen)
        assert library.n_subtasks(len(factors)) == 0  # the top layer has no subtasks
        view = library.view()
        for layer in range(len(view.layers) - 1):  # layer l + 1's states are layer l's subtasks
            assert view.layers[layer + 1].n_interior == view.factors[layer].n_subtasks
        checked += 1
    assert library.n_seen == 39 and checked == len(stream)
    assert library.n_subtasks(0) == 39 // factors[0]


def replay_creators(stream, factors, agents):
    """Who created each subtask, from the records alone (sorted agents, state then next)."""
    seen: set[int] = set()
    creators = [[] for _ in factors]
    counters = [0] * len(factors)

    def count(layer: int, agent: str) -> None:
        if layer >= len(factors):
            return
        counters[layer] += 1
        if counters[layer] == factors[layer]:
            counters[layer] = 0
            creators[layer].append(agent)
            count(layer + 1, agent)

    for step in stream:
        by_agent = {a: [e for b, e in step if b == a] for a in agents}
        for agent in sorted(by_agent):
            for experience in by_agent[agent]:
                for state in (experience.state, experience.state_next):
                    if state not in seen:
                        seen.add(state)
                        count(0, agent)
    return [tuple(c) for c in creators]


def test_creators_follow_the_records_in_sorted_agent_order(tables) -> None:
    passive, _, agents = tables
    # Three foragers starting in different rooms, so each one discovers states.
    stream = spread_stream(passive, agents, 200, seed=5)
    library = new_library(tables)
    feed(library, stream)
    expected = replay_creators(stream, SMALL_CONFIG.genesis_factors, agents)
    assert library.subtask_creators(0) == expected[0]
    assert library.subtask_creators(1) == expected[1]
    assert len(library.subtask_creators(0)) == library.n_subtasks(0) == library.n_seen // 3 >= 12
    assert set(library.subtask_creators(0)) == set(agents)  # every forager created some
    users = library.subtask_users()
    assert len(users) == library.n_subtasks(0)
    for creator, used_by in zip(library.subtask_creators(0), users, strict=True):
        assert creator in used_by
        assert used_by <= set(agents)


def test_play_foragers_reports_provenance_consistently() -> None:
    env = rooms_env(n_agents=3)
    foragers, libraries = make_foragers("online", env, 4, config=SMALL_CONFIG)
    result = play_foragers(env, foragers, libraries, seed=4, steps=150, checkpoints=[150])
    library = libraries["forager_0"]
    assert all(libraries[a] is library for a in AGENTS)
    assert sum(result.subtasks_created.values()) == library.n_subtasks(0) == library.n_seen // 3
    creators = library.subtask_creators(0)
    for agent in AGENTS:
        assert result.subtasks_created[agent] == creators.count(agent)
        borrowed = sum(
            1
            for c, u in zip(creators, library.subtask_users(), strict=True)
            if c != agent and agent in u
        )
        assert result.subtasks_borrowed[agent] == borrowed


def test_users_depend_only_on_the_records(tables, stream) -> None:
    reading, silent = new_library(tables), new_library(tables)
    feed(reading, stream, view_every_step=True)
    feed(silent, stream, view_every_step=False)
    assert reading.subtask_creators(0) == silent.subtask_creators(0)
    assert reading.subtask_users() == silent.subtask_users()


# ----------------------------------------------------------------------------- commit order
def test_commit_is_independent_of_record_order(tables, stream) -> None:
    libraries = [new_library(tables) for _ in range(3)]
    rng = np.random.default_rng(3)
    orders = [
        None,
        lambda step: list(reversed(step)),
        lambda step: [step[i] for i in rng.permutation(len(step))],
    ]
    for step in stream:
        for library, order in zip(libraries, orders, strict=True):
            library.view()
            for agent, experience in step if order is None else order(step):
                library.record(agent, experience)
            library.commit()
    reference = snapshot(libraries[0])
    assert reference["n_subtasks"][0] == 13 and "layer2.states" in reference
    for library in libraries[1:]:
        assert_snapshots_equal(reference, snapshot(library))


def test_agent_order_at_construction_does_not_matter(tables, stream) -> None:
    a = new_library(tables, agents=AGENTS)
    b = new_library(tables, agents=list(reversed(AGENTS)))
    assert a.agents == b.agents == tuple(AGENTS)
    feed(a, stream[:80])
    feed(b, stream[:80])
    assert_snapshots_equal(snapshot(a), snapshot(b))


def test_multi_forager_runs_ignore_dict_order() -> None:
    """Two runs with one seed are identical whatever the order of the actions dict."""
    logs, libraries = [], []
    for reverse in (False, True):
        env = rooms_env(n_agents=3)
        foragers, libs = make_foragers("online", env, 21, config=SMALL_CONFIG)
        if reverse:  # agents dict built in reversed insertion order
            foragers = dict(reversed(list(foragers.items())))
            libs = dict(reversed(list(libs.items())))
        observations, _ = env.reset(seed=21)
        log, _ = run_loop(env, foragers, libs, observations, 150, reverse=reverse)
        logs.append(log)
        libraries.append(libs["forager_0"])
    assert logs[0] == logs[1]
    assert len({step[1] for step in logs[0]}) > 50  # the foragers really moved
    assert_snapshots_equal(snapshot(libraries[0]), snapshot(libraries[1]))


# ----------------------------------------------------------------------------- bad input
BAD_RECORDS = [
    ("forager_9", Experience(0, 1, 0.0), ValueError, "forager_9"),
    ("forager_0", Experience(-1, 1, 0.0), ValueError, "state"),
    ("forager_0", Experience(0, 39, 0.0), ValueError, "state_next"),
    ("forager_0", Experience(2.0, 1, 0.0), ValueError, "state"),
    ("forager_0", Experience(True, 1, 0.0), ValueError, "state"),
    ("forager_0", Experience(0, "1", 0.0), ValueError, "state_next"),
    ("forager_0", Experience(0, 1, float("nan")), ValueError, "reward"),
    ("forager_0", Experience(0, 1, float("inf")), ValueError, "reward"),
    ("forager_0", (0, 1, 0.0), TypeError, "Experience"),
]


@pytest.mark.parametrize(("agent", "experience", "error", "word"), BAD_RECORDS)
def test_bad_record_raises_and_leaves_the_library_unchanged(
    tables, stream, agent, experience, error, word
) -> None:
    library, twin = new_library(tables), new_library(tables)
    feed(library, stream[:40])
    feed(twin, stream[:40])
    before = snapshot(library)
    with pytest.raises(error, match=word):
        library.record(agent, experience)
    assert_snapshots_equal(before, snapshot(library), "after the failed record")
    # Nothing was queued: the next commits match a twin that never saw the bad record.
    feed(library, stream[40:60])
    feed(twin, stream[40:60])
    assert_snapshots_equal(snapshot(twin), snapshot(library), "after further commits")


def test_bad_record_among_good_ones_keeps_the_good_ones(tables, stream) -> None:
    library, twin = new_library(tables), new_library(tables)
    feed(library, stream[:30])
    feed(twin, stream[:30])
    step = stream[30]
    for agent, experience in step[:2]:
        library.record(agent, experience)
    with pytest.raises(ValueError, match="reward"):
        library.record("forager_2", Experience(0, 1, float("-inf")))
    for agent, experience in step[2:]:
        library.record(agent, experience)
    library.commit()
    feed(twin, [step], view_every_step=False)
    assert_snapshots_equal(snapshot(twin), snapshot(library))


def test_record_none_is_a_no_op(tables, stream) -> None:
    library = new_library(tables)
    feed(library, stream[:20])
    before = snapshot(library)
    library.record("forager_1", None)
    assert_snapshots_equal(before, snapshot(library))


@pytest.mark.parametrize(
    ("make", "error", "word"),
    [
        (lambda P, M: (P.toarray(), M), TypeError, "passive_dynamics"),
        (lambda P, M: (sp.csr_array(P[:, :-1]), M), ValueError, "square"),
        (lambda P, M: (sp.csr_array(P * 2.0), M), ValueError, "distributions"),
        (lambda P, M: (P, M[:-1]), ValueError, "move_table"),
        (lambda P, M: (P, M.astype(float)), ValueError, "move_table"),
        (lambda P, M: (P, np.where(M == M.max(), 10**6, M)), ValueError, "move_table"),
    ],
)
def test_constructor_rejects_malformed_tables(tables, make, error, word) -> None:
    passive, moves, _ = tables
    with pytest.raises(error, match=word):
        SharedTaskLibrary(*make(passive, moves), SMALL_CONFIG)


def test_constructor_rejects_bad_config_and_agents(tables) -> None:
    passive, moves, _ = tables
    with pytest.raises(TypeError, match="config"):
        SharedTaskLibrary(passive, moves, {"genesis_factors": (3, 2)})
    with pytest.raises(TypeError, match="agent"):
        SharedTaskLibrary(passive, moves, SMALL_CONFIG, agents=[3])


# ----------------------------------------------------------------------------- joining
def test_a_forager_may_join_at_any_time(tables, stream) -> None:
    library = new_library(tables, agents=["forager_0"])
    solo = [[(a, e) for a, e in step if a == "forager_0"] for step in stream]
    feed(library, solo[:50])
    with pytest.raises(ValueError, match="forager_2"):
        library.record("forager_2", stream[50][2][1])
    seen_before = library.n_seen
    library.join("forager_2")
    library.join("forager_2")  # joining twice is harmless
    assert library.agents == ("forager_0", "forager_2")
    late = [[(a, e) for a, e in step if a != "forager_1"] for step in stream[50:]]
    feed(library, late)
    # forager_2's states entered the model; the result equals a library that knew it from the
    # start and got the same records.
    reference = new_library(tables, agents=["forager_0", "forager_2"])
    feed(reference, solo[:50] + late)
    assert_snapshots_equal(snapshot(reference), snapshot(library))
    visited_by_2 = {e.state_next for step in late for a, e in step if a == "forager_2"}
    assert visited_by_2 <= set(library.seen_states.tolist())
    assert library.n_seen > seen_before
    counts = library.view().shared_counts
    expected = np.zeros(39)
    for step in solo[:50] + late:
        for _, e in step:
            expected[e.state_next] += 1
    np.testing.assert_array_equal(counts, expected)
    with pytest.raises(TypeError):
        library.join(3)
    with pytest.raises(TypeError):
        library.join("")


def test_newcomer_in_play_foragers_records_nothing_before_joining() -> None:
    env = rooms_env(n_agents=2)
    foragers, libraries = make_foragers("online", env, 2, config=SMALL_CONFIG)
    result = play_foragers(
        env,
        foragers,
        libraries,
        seed=2,
        steps=120,
        checkpoints=[120],
        join_at={"forager_1": 60},
    )
    library = libraries["forager_0"]
    assert result.joined_at == {"forager_0": 0, "forager_1": 60}
    # Each forager's own counts cover only the steps it played; the library's shared counts are
    # their sum, so the newcomer's 60 idle steps left no trace.
    assert foragers["forager_0"].counts.sum() == 120
    assert foragers["forager_1"].counts.sum() == 60
    np.testing.assert_array_equal(
        library.view().shared_counts, foragers["forager_0"].counts + foragers["forager_1"].counts
    )


# ----------------------------------------------------------------------------- counts
@pytest.mark.parametrize("scope", ["agent", "shared"])
def test_shared_counts_sum_every_foragers_visits(scope) -> None:
    env = rooms_env(n_agents=3)
    config, behaviour = split_settings({"genesis_factors": (3, 2), "count_scope": scope})
    foragers, libraries = make_foragers("online", env, 8, config=config, forager_config=behaviour)
    observations, _ = env.reset(seed=8)
    run_loop(env, foragers, libraries, observations, 100)
    total = sum(foragers[a].counts for a in AGENTS)
    view = libraries["forager_0"].view()
    np.testing.assert_array_equal(view.shared_counts, total)
    assert view.shared_counts.sum() == 300
    assert all(foragers[a].counts.sum() == 100 for a in AGENTS)


def test_count_scope_changes_the_behaviour() -> None:
    logs = []
    for scope in ("agent", "shared"):
        env = rooms_env(n_agents=3)
        config, behaviour = split_settings({"genesis_factors": (3, 2), "count_scope": scope})
        foragers, libraries = make_foragers(
            "explore", env, 8, config=config, forager_config=behaviour
        )
        observations, _ = env.reset(seed=8)
        log, _ = run_loop(env, foragers, libraries, observations, 100)
        logs.append(log)
    assert logs[0] != logs[1]


def test_independent_libraries_are_one_per_forager() -> None:
    env = rooms_env(n_agents=3)
    foragers, libraries = make_foragers(
        "online", env, 6, config=SMALL_CONFIG, library="independent"
    )
    assert len({id(libraries[a]) for a in AGENTS}) == 3
    observations, _ = env.reset(seed=6)
    start = {a: int(observations[a]) for a in AGENTS}
    log, _ = run_loop(env, foragers, libraries, observations, 80)
    for index, agent in enumerate(AGENTS):
        library = libraries[agent]
        assert library.agents == (agent,)
        visited = {start[agent]} | {step[1][index] for step in log}
        assert set(library.seen_states.tolist()) == visited
        np.testing.assert_array_equal(library.view().shared_counts, foragers[agent].counts)
        assert library.n_subtasks(0) == library.n_seen // 3
        with pytest.raises(ValueError, match="unknown forager"):
            library.record(AGENTS[(index + 1) % 3], Experience(0, 1, 0.0))


# ----------------------------------------------------------------------------- views
def frozen_arrays(view) -> dict[str, np.ndarray]:
    arrays = {"local_index": view.local_index, "shared_counts": view.shared_counts}
    for i, a in enumerate(view.membership):
        arrays[f"membership{i}"] = a
    for i, a in enumerate(view.occupancy):
        arrays[f"occupancy{i}"] = a
    for i, a in enumerate(view.access):
        arrays[f"access{i}"] = a
    for s in (0, 5, 20):
        arrays[f"neighbours{s}"] = view.neighbours[s]
        arrays[f"neighbour_probs{s}"] = view.neighbour_probs[s]
        arrays[f"neighbour_actions{s}"] = view.neighbour_actions[s]
    for i, model in enumerate(view.layers):
        arrays[f"layer{i}.states"] = model.states
        arrays[f"layer{i}.frontier_mass"] = model.frontier_mass
        arrays[f"layer{i}.reward"] = model.exponentiated_reward
        arrays[f"layer{i}.frontier_z"] = model.frontier_desirability
        if model.copy_basis is not None:
            arrays[f"layer{i}.copy_basis"] = model.copy_basis
    if view.subtask_basis is not None:
        arrays["subtask_basis"] = view.subtask_basis
    return arrays


@pytest.mark.parametrize("form", ["weights", "mixture"])
def test_view_arrays_are_read_only(tables, stream, form) -> None:
    config = OnlineConfig(genesis_factors=(3, 2), mixture_basis=form == "mixture")
    library = new_library(tables, config)
    feed(library, stream[:100])
    view = library.view()
    assert len(view.layers) == 3
    arrays = frozen_arrays(view)
    assert ("subtask_basis" in arrays) == (form == "mixture")
    for name, array in arrays.items():
        assert not array.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            array.flat[0] = 1.0
    with pytest.raises(AttributeError):
        view.version = 99
    assert library.version == view.version


def test_view_exposes_no_writeable_library_state(tables, stream) -> None:
    library = new_library(tables)
    feed(library, stream[:100])
    view = library.view()
    exposed = {}
    for i, f in enumerate(view.factors):
        exposed[f"D{i}"] = f.subtask_factor
        exposed[f"W{i}"] = f.mixing_factor
    for i, model in enumerate(view.layers):
        dyn = model.interior_dynamics
        exposed[f"layer{i}.dynamics"] = dyn.data if sp.issparse(dyn) else np.asarray(dyn)
    writeable = [name for name, array in exposed.items() if array.flags.writeable]
    assert writeable == []


def test_view_is_consistent_within_a_step(tables, stream) -> None:
    library = new_library(tables)
    feed(library, stream[:60])
    view = library.view()
    assert library.view() is view  # no change, same snapshot
    before = snapshot(library)
    kept = {name: np.array(a) for name, a in frozen_arrays(view).items()}
    for agent, experience in stream[60]:  # records are queued, nothing changes yet
        library.record(agent, experience)
    assert library.view() is view
    assert_snapshots_equal(before, snapshot(library))
    version = library.commit()
    feed(library, stream[61:100])
    assert library.view().version >= version > before["version"]
    assert library.view() is not view
    # The old snapshot's model did not move under its holder.
    for name, array in frozen_arrays(view).items():
        if name != "shared_counts":  # documented as the live shared counter
            np.testing.assert_array_equal(array, kept[name], err_msg=name)


def test_commit_without_records_or_refresh_keeps_the_version(tables, stream) -> None:
    config = OnlineConfig(
        genesis_factors=(3, 2), refresh_interval=1, nmf_interval=10**6, nmf_interval_max=10**6
    )
    library = new_library(tables, config)
    feed(library, stream[:10])
    version = library.version
    view = library.view()
    for _ in range(5):
        assert library.commit() == version
    assert library.view() is view


def test_the_version_changes_with_the_model_not_with_the_map_alone(tables, stream) -> None:
    """New states wait for the next rebuild; until it runs the model (and the version that
    foragers recompose on) is unchanged, though the map has grown."""
    config = OnlineConfig(refresh_interval=5, nmf_interval=10**6, nmf_interval_max=10**6)
    library = new_library(tables, config)
    feed(library, stream[:1])  # the first rebuild is due at once
    assert library.version == 1 and library.n_seen > 0
    seen, version, view = library.n_seen, library.version, library.view()
    grown_between_rebuilds = False
    for step in stream[1:40]:
        for agent, experience in step:
            library.record(agent, experience)
        before = library._last_rebuild
        library.commit()
        rebuilt = library._last_rebuild != before
        if rebuilt:
            assert library.version == version + 1 and library.view() is not view
            version, view = library.version, library.view()
        else:
            assert library.version == version and library.view() is view
            grown_between_rebuilds |= library.n_seen > seen
        seen = library.n_seen
    assert grown_between_rebuilds  # the case this test is about did occur
