"""The forager's incremental state equals a fresh recomputation from its counts.

Property tests over random small worlds, forager counts and step sequences (hypothesis):

* the copy weights a forager holds between recompositions are, bit for bit, the weight rule
  applied to its current counts (:func:`~mlmdp_marl.forager_kernels.copy_weights`);
* every recomposition equals an independent dense recomputation from the counts: the layers'
  desirabilities by dense products and the base copy basis by a dense solve of
  ``Z = (I - M R / (1 + eps))^{-1} M eps / (1 + eps)``, to 1e-9 in log space;
* z at the next states, which is all that ``act`` reads, equals ``Z w + s z_frontier`` of
  that dense solve (and the discounted frontier value where a next state is not modelled);
* a batch of foragers recomposes each exactly as it would alone;
* a run is a function of its seed, whatever the order of the foragers' dict.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from library_fixtures import SMALL_CONFIG, rooms_env

from mlmdp_marl.agents import ForagerConfig, HierarchicalForager
from mlmdp_marl.agents.hierarchical import base_sharpness, composes_weights, recompose
from mlmdp_marl.experiments.episodes import library_for, make_foragers, play_foragers
from mlmdp_marl.forager_kernels import LOG_TOP, copy_weights, range_scaled


def dense_copy_basis(model) -> np.ndarray:
    """Z of a layer by a dense solve of its own dynamics (independent of its factorisation)."""
    n = model.n_interior
    eps = model.boundary_mass
    R = model.interior_dynamics
    R = R.toarray() if hasattr(R, "toarray") else np.asarray(R)
    m = np.asarray(model.exponentiated_reward)
    A = np.eye(n) - (m / (1 + eps))[:, None] * R
    return np.maximum(np.linalg.solve(A, np.diag(m * eps / (1 + eps))), 0.0)


def _composed(membership, upper, kappa):
    drive = membership @ upper
    if not drive.max() > 0:
        return np.zeros(membership.shape[0])
    with np.errstate(divide="ignore"):
        return kappa * np.maximum(np.log(drive / drive.max()), -1e5 / max(kappa, 1.0))


def _ranged_dense(log_w, Z, frontier, here, near):
    def z_here(shift):
        return float(
            (Z @ np.exp(log_w + shift))[here] + np.exp(min(shift, LOG_TOP)) * frontier[here]
        )

    return range_scaled(log_w, z_here, near)


def reference_recomposition(view, counts, here, condition, config):
    """(log w, scale) of the base layer from ``counts`` (n_0,), with dense numpy products."""
    layers = view.layers
    # the base layer's novelty reads counts in units of max(mean, 1) in the "relative" form;
    # the higher layers read raw counts
    unit = max(counts.mean(), 1.0) if config.novelty_form == "relative" else 1.0
    log_w = -base_sharpness(condition, config) * (counts / unit - (counts / unit).min())
    if composes_weights(condition, config) and len(layers) >= 2 and view.n_subtasks(0) >= 2:
        occupancy = [counts]
        for layer in range(1, len(layers)):
            occupancy.append(occupancy[-1] @ view.occupancy[layer - 1])
        positions, p = [here], None
        for layer in range(1, len(layers)):
            O = view.occupancy[layer - 1]
            p = (O[here] if here >= 0 else O.sum(axis=0)) if p is None else p @ O
            positions.append(int(np.argmax(p)) if p.size and p.max() > 0 else -1)
        u = [None] * len(layers)
        for layer in range(len(layers) - 1, 0, -1):
            model = layers[layer]
            occ = occupancy[layer]
            lw = -config.higher_novelty_sharpness * (occ - occ.min())
            if layer + 1 < len(layers) and view.n_subtasks(layer) >= 2:
                lw = lw + _composed(
                    view.membership[layer], u[layer + 1], config.instruction_sharpness
                )
            Z, zf, pos = np.asarray(model.copy_basis), model.frontier_desirability, positions[layer]
            scale = 1.0
            if pos >= 0:
                lw, scale = _ranged_dense(lw, Z, zf, pos, lw[pos])
            u[layer] = Z @ np.exp(lw) + scale * zf
        log_w = log_w + _composed(view.membership[0], u[1], config.instruction_sharpness)
    base = layers[0]
    Z0 = dense_copy_basis(base)
    scale = 1.0
    if here >= 0:
        near = log_w[here]
        if view.membership and view.membership[0].shape[1]:
            column = view.membership[0][:, int(np.argmax(view.membership[0][here]))]
            pool = log_w[column >= 0.5 * column.max()]
            near = pool[np.isfinite(pool)].max() if np.isfinite(pool).any() else near
        log_w, scale = _ranged_dense(log_w, Z0, base.frontier_desirability, here, near)
    return log_w, scale, Z0


def check_against_reference(forager, view, state) -> None:
    base = view.layers[0]
    counts = forager._count_source(view)[base.states]
    here = int(view.local_index[state])
    want, scale, Z0 = reference_recomposition(view, counts, here, forager.condition, forager.config)
    unit = max(counts.mean(), 1.0) if forager.config.novelty_form == "relative" else 1.0
    assert forager._count_unit == pytest.approx(unit, rel=1e-12)
    got = forager.offsets - base_sharpness(forager.condition, forager.config) * (counts / unit)
    finite = np.isfinite(want)
    margin = 1e-6  # entries this close to the flush floor may fall either side of it
    floor = (
        np.log(max((Z0[here] @ np.exp(want)) + scale * base.frontier_desirability[here], 1e-300))
        - 80
        if here >= 0
        else -np.inf
    )
    clear = np.abs(np.where(finite, want, -1e300) - floor) > margin
    assert np.array_equal(np.isfinite(got)[clear], finite[clear])
    both = finite & np.isfinite(got)
    np.testing.assert_allclose(got[both], want[both], rtol=1e-9, atol=1e-9)
    assert forager.frontier_scale == pytest.approx(scale, rel=1e-9)
    # z at the next states, as act reads it
    targets = view.neighbours[state]
    local = view.local_index[targets]
    z_ref = Z0 @ forager.weights + forager.frontier_scale * base.frontier_desirability
    beta = base_sharpness(forager.condition, forager.config)
    optimism = view.config.frontier_optimism
    frontier_value = (
        optimism
        * forager.frontier_scale
        * np.exp(-beta * forager._count_source(view)[targets] / unit)
    )
    want_z = np.where(local >= 0, z_ref[np.maximum(local, 0)], frontier_value)
    np.testing.assert_allclose(forager.desirability_at(view, state), want_z, rtol=1e-9, atol=0)


CONDITION = st.sampled_from(["online", "explore", "hier"])
BEHAVIOUR = st.builds(
    ForagerConfig,
    novelty_sharpness=st.sampled_from([0.5, 3.0, 10.0]),
    higher_novelty_sharpness=st.sampled_from([10.0, 300.0]),
    instruction_sharpness=st.sampled_from([5.0, 20.0]),
    recompose_interval=st.integers(1, 12),
    count_scope=st.sampled_from(["agent", "shared"]),
    novelty_form=st.sampled_from(["count", "relative"]),
)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n_rooms=st.integers(2, 5),
    room_size=st.integers(3, 4),
    n_agents=st.integers(1, 3),
    steps=st.integers(20, 260),
    seed=st.integers(0, 10_000),
    condition=CONDITION,
    behaviour=BEHAVIOUR,
)
def test_incremental_state_equals_a_fresh_recomputation(
    n_rooms, room_size, n_agents, steps, seed, condition, behaviour
) -> None:
    env = rooms_env(n_agents=n_agents, n_rooms=n_rooms, room_size=room_size, max_cycles=steps)
    library = library_for(env, SMALL_CONFIG)
    agents = sorted(env.possible_agents)
    rng = np.random.default_rng(seed)
    foragers = {
        a: HierarchicalForager(
            a, env.unwrapped.layout.n_states, condition=condition, config=behaviour, rng=rng
        )
        for a in agents
    }
    observations, _ = env.reset(seed=seed)
    checked = 0
    for _ in range(steps):
        view = library.view()
        actions = {a: foragers[a].act(observations[a], view) for a in agents}
        for a in agents:
            forager = foragers[a]
            if view.layers and forager._version == view.version and forager.weights.size:
                counts = forager._count_source(view)[view.layers[0].states]
                counts = counts / forager._count_unit  # 1 in the raw-count form
                beta = base_sharpness(condition, behaviour)
                np.testing.assert_array_equal(
                    forager.weights, copy_weights(forager.offsets[None], counts[None], beta)[0]
                )
                if forager._since_refresh == 0:  # recomposed in this act
                    check_against_reference(forager, view, int(observations[a]))
                    checked += 1
        nxt, rewards, _, _, _ = env.step(actions)
        for a in agents:
            library.record(
                a, foragers[a].observe(observations[a], actions[a], rewards[a], nxt[a], view)
            )
        library.commit()
        observations = nxt
    assert checked > 0


@pytest.mark.parametrize("condition", ["online", "explore", "hier"])
def test_a_batch_recomposes_each_forager_as_alone(condition) -> None:
    env = rooms_env(n_agents=4)
    foragers, libraries = make_foragers(condition, env, 3, config=SMALL_CONFIG, library="shared")
    play_foragers(env, foragers, libraries, seed=3, steps=300, checkpoints=[300])
    view = libraries["forager_0"].view()
    agents = sorted(foragers)
    states = [int(view.layers[0].states[k * 5]) for k in range(len(agents))]
    batch = [copy.deepcopy(foragers[a]) for a in agents]
    recompose(view, batch, states)
    for forager, state, a in zip(batch, states, agents, strict=True):
        alone = copy.deepcopy(foragers[a])
        recompose(view, [alone], [state])
        np.testing.assert_array_equal(forager.offsets, alone.offsets)
        np.testing.assert_array_equal(forager.weights, alone.weights)
        assert forager.frontier_scale == alone.frontier_scale


def test_state_tables_hold_their_own_row_and_recompose_reads_them() -> None:
    """A table's ``slot`` is the state's own copy-basis row (against a dense solve), stays valid
    as the store grows, and recomposing with the tables equals recomposing without them."""
    from mlmdp_marl.agents.tables import ROW_FLOOR, basis_rows, state_table

    env = rooms_env(n_agents=1, n_rooms=6, room_size=4)
    foragers, libraries = make_foragers("online", env, 5, config=SMALL_CONFIG, library="shared")
    play_foragers(env, foragers, libraries, seed=5, steps=600, checkpoints=[600])
    view = libraries["forager_0"].view()
    base = view.layers[0]
    Z = dense_copy_basis(base)
    base._cache.pop("state_tables", None)  # tables and rows solved afresh, a few first
    base._cache.pop("basis_rows", None)
    first = [int(s) for s in base.states[:3]]
    tables = {s: state_table(view, s) for s in first}
    capacity = basis_rows(base).store.shape[0]
    tables.update({s: state_table(view, s) for s in range(view.n_states)})
    assert basis_rows(base).store.shape[0] > capacity  # the store grew after the first tables
    store = basis_rows(base).store
    for state, table in tables.items():
        here = int(view.local_index[state])
        assert table.here == here
        if here < 0:
            assert table.slot == -1
            continue
        expected = np.where(Z[here] < ROW_FLOOR, 0.0, Z[here])
        np.testing.assert_allclose(store[table.slot], expected, rtol=1e-9, atol=1e-300)
    forager = foragers["forager_0"]
    states = [int(s) for s in base.states[::7]]
    for state in states:
        with_tables, without = copy.deepcopy(forager), copy.deepcopy(forager)
        recompose(view, [with_tables], [state], [tables[state]])
        recompose(view, [without], [state])
        np.testing.assert_array_equal(with_tables.weights, without.weights)
        np.testing.assert_array_equal(with_tables.offsets, without.offsets)
        assert with_tables.frontier_scale == without.frontier_scale
    with pytest.raises(ValueError, match="one state table per forager"):
        recompose(view, [forager], [states[0]], [tables[states[0]], tables[states[1]]])


def _fingerprint(order: list[str]):
    env = rooms_env(n_agents=3)
    foragers, libraries = make_foragers("online", env, 11, config=SMALL_CONFIG, library="shared")
    foragers = {a: foragers[a] for a in order}
    result = play_foragers(env, foragers, libraries, seed=11, steps=400, checkpoints=[400])
    return (
        result.goals_at,
        {a: foragers[a].counts.tobytes() for a in order},
        {a: foragers[a].weights.tobytes() for a in order},
        {a: foragers[a].rng.bit_generator.state["state"]["state"] for a in order},
    )


def test_a_run_is_a_function_of_its_seed_whatever_the_dict_order() -> None:
    agents = ["forager_0", "forager_1", "forager_2"]
    first = _fingerprint(agents)
    assert _fingerprint(agents) == first
    assert _fingerprint(agents[::-1]) == first


@pytest.mark.parametrize("columns", [False, True])
def test_basis_rows_and_columns_equal_the_dense_basis_as_the_store_grows(columns) -> None:
    from mlmdp_marl.agents.tables import ROW_FLOOR, BasisRows
    from mlmdp_marl.experiments.ablations import reveal_map

    env = rooms_env(n_agents=1, n_rooms=6, room_size=4)
    library = library_for(env, SMALL_CONFIG)
    reveal_map(library, env.unwrapped.layout)
    base = library.view().layers[0]
    Z = dense_copy_basis(base)
    want = Z.T if columns else Z
    rows = BasisRows(base, columns=columns)
    order = np.random.default_rng(0).permutation(base.n_interior)
    for start in range(0, order.size, 7):  # the store grows past its first capacity
        chunk = order[start : start + 7]
        got = rows.rows(chunk)
        expected = np.where(want[chunk] < ROW_FLOOR, 0.0, want[chunk])
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(
        rows.rows(order), np.where(want[order] < ROW_FLOOR, 0, want[order]), rtol=1e-9, atol=1e-300
    )


def test_flat_kinds_get_a_flat_library_and_behave_as_with_a_full_one() -> None:
    """explore never reads the hierarchy: its library builds none, and its run is the same."""
    from mlmdp_marl.online import OnlineConfig

    runs = []
    for genesis in ((3, 2), ()):
        env = rooms_env(n_agents=2)
        library = library_for(env, OnlineConfig(genesis_factors=genesis))
        agents = sorted(env.possible_agents)
        n_states = env.unwrapped.layout.n_states
        foragers = {
            a: HierarchicalForager(a, n_states, condition="explore", rng=k)
            for k, a in enumerate(agents)
        }
        result = play_foragers(
            env, foragers, dict.fromkeys(agents, library), seed=4, steps=400, checkpoints=[400]
        )
        assert library.view().n_layers == (3 if genesis else 1)
        runs.append((result.goals_at, {a: f.counts.tobytes() for a, f in foragers.items()}))
    # the same run: explore reads the hierarchy only in range scaling's last fallback (its own
    # subtask's best weight when z at the forager stays 0), which does not fire here
    assert runs[0] == runs[1]
    env = rooms_env(n_agents=2)
    _, libraries = make_foragers(
        "explore", env, 4, config=OnlineConfig(genesis_factors=(3, 2)), library="shared"
    )
    assert libraries["forager_0"].config.genesis_factors == ()  # make_foragers builds it flat
    # asked for directly, a flat library is a base layer alone, and still learns the map
    env = rooms_env(n_agents=1)
    foragers, libraries = make_foragers(
        "online", env, 4, config=OnlineConfig(genesis_factors=()), library="shared"
    )
    play_foragers(env, foragers, libraries, seed=4, steps=300, checkpoints=[300])
    library = libraries["forager_0"]
    assert library.view().n_layers == 1 and library.n_seen > 10
    assert library.subtask_creators(0) == ()


def test_foragers_sharing_one_library_may_behave_differently() -> None:
    """Each forager reads its own ForagerConfig; a shared library does not impose one."""
    env = rooms_env(n_agents=2)
    library = library_for(env, SMALL_CONFIG)
    n_states = env.unwrapped.layout.n_states
    configs = {
        "forager_0": ForagerConfig(novelty_sharpness=10.0, recompose_interval=3),
        "forager_1": ForagerConfig(novelty_sharpness=0.5, instruction_sharpness=5.0),
    }
    foragers = {
        a: HierarchicalForager(a, n_states, config=configs[a], rng=k)
        for k, a in enumerate(sorted(configs))
    }
    play_foragers(
        env, foragers, dict.fromkeys(foragers, library), seed=2, steps=300, checkpoints=[300]
    )
    view = library.view()
    for agent, forager in foragers.items():
        assert forager.config == configs[agent]
        state = int(view.layers[0].states[7])
        recompose(view, [forager], [state])  # alone, with its own config
        check_against_reference(forager, view, state)
    # the two configs give two different compositions of the same counts
    twin = HierarchicalForager("forager_1", n_states, config=configs["forager_0"], rng=1)
    twin.counts[:] = foragers["forager_1"].counts
    recompose(view, [twin], [state])
    assert not np.allclose(twin.offsets, foragers["forager_1"].offsets)


@pytest.mark.parametrize("scope", ["agent", "shared"])
def test_a_copied_forager_continues_as_the_original(scope) -> None:
    """Pickled (or deep-copied) between two recompositions, a forager goes on as if not."""
    import pickle

    from mlmdp_marl.experiments.loop import step_loop

    runs = []
    for copy_at in (None, 404):
        env = rooms_env(n_agents=1)
        library = library_for(env, SMALL_CONFIG)
        forager = HierarchicalForager(
            "forager_0",
            env.unwrapped.layout.n_states,
            config=ForagerConfig(count_scope=scope, recompose_interval=10),
            rng=3,
        )
        holder = {"forager_0": forager}

        def swap(step, *rest, holder=holder, copy_at=copy_at):
            if step == copy_at:
                holder["forager_0"].__dict__.update(
                    pickle.loads(pickle.dumps(holder["forager_0"])).__dict__
                )

        step_loop(env, holder, {"forager_0": library}, seed=3, steps=800, after_step=swap)
        runs.append((forager.counts.tobytes(), forager.weights.tobytes()))
    assert runs[0] == runs[1]


def test_observe_refuses_bad_input_before_changing_anything() -> None:
    env = rooms_env(n_agents=1)
    foragers, libraries = make_foragers("online", env, 0, config=SMALL_CONFIG)
    play_foragers(env, foragers, libraries, seed=0, steps=50, checkpoints=[50])
    forager, view = foragers["forager_0"], libraries["forager_0"].view()
    state = int(view.layers[0].states[0])
    before = (forager.counts.copy(), forager.weights.copy(), forager._since_refresh)
    for kwargs, error, word in [
        ({"reward": "x"}, TypeError, "reward"),
        ({"reward": None}, TypeError, "reward"),
        ({"reward": float("nan")}, ValueError, "reward"),
        ({"action": "zz"}, TypeError, "action"),
        ({"action": True}, TypeError, "action"),
        ({"view": "garbage"}, TypeError, "view"),
    ]:
        args = {"action": 0, "reward": 0.0, "view": view, **kwargs}
        with pytest.raises(error, match=word):
            forager.observe(state, args["action"], args["reward"], state, args["view"])
        np.testing.assert_array_equal(forager.counts, before[0])
        np.testing.assert_array_equal(forager.weights, before[1])
        assert forager._since_refresh == before[2]


@pytest.mark.parametrize(
    ("join_at", "word"),
    [
        ({"forager_9": 5}, "forager_9"),
        ({"forager_0": -1}, "join_at"),
        ({"forager_0": True}, "join_at"),
    ],
)
def test_the_step_loop_refuses_a_bad_join_at(join_at, word) -> None:
    from mlmdp_marl.experiments.loop import step_loop

    env = rooms_env(n_agents=1)
    foragers, libraries = make_foragers("online", env, 0, config=SMALL_CONFIG)
    with pytest.raises(ValueError, match=word):
        step_loop(env, foragers, libraries, seed=0, steps=5, join_at=join_at)
    assert foragers["forager_0"].counts.sum() == 0 and libraries["forager_0"].n_seen == 0


def test_recompose_refuses_a_batch_of_mixed_configs_before_changing_anything() -> None:
    env = rooms_env(n_agents=2)
    foragers, libraries = make_foragers("online", env, 1, config=SMALL_CONFIG)
    play_foragers(env, foragers, libraries, seed=1, steps=60, checkpoints=[60])
    view = libraries["forager_0"].view()
    other = HierarchicalForager(
        "forager_1", env.unwrapped.layout.n_states, config=ForagerConfig(novelty_sharpness=9.0)
    )
    first = foragers["forager_0"]
    before = (first.weights.copy(), first._version, first._since_refresh)
    state = int(view.layers[0].states[0])
    with pytest.raises(ValueError, match="one config"):
        recompose(view, [first, other], [state, state])
    np.testing.assert_array_equal(first.weights, before[0])
    assert (first._version, first._since_refresh) == before[1:]
