"""The online hierarchy as pure functions (the paper's section 3), against dense references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from library_fixtures import env_tables, feed, random_walk_stream, rooms_env

from envs.layout import GridLayout
from mlmdp_marl import LMDP
from mlmdp_marl.agents import ForagerConfig, split_settings
from mlmdp_marl.forager_kernels import controlled_row, novelty_row
from mlmdp_marl.hierarchy import augment_layer, first_exit_flows, higher_layer_lmdp
from mlmdp_marl.online import (
    BIRTH_BOOST,
    FactorPair,
    OnlineConfig,
    access_matrix,
    build_base_layer,
    build_higher_layer,
    dense_copy_basis,
    grow_factors,
    kl_divergence,
    layer_desirability,
    refine_factors,
    subtask_basis,
)
from shared_library import SharedTaskLibrary


def corridor_passive(n: int) -> sp.csr_array:
    return GridLayout.corridor(n).passive_dynamics()


def bump_factors(positions: np.ndarray, centres, width: float = 2.0, seed: int = 0) -> FactorPair:
    """Localised positive factors (one Gaussian bump per subtask)."""
    positions = np.asarray(positions, dtype=float)
    diff = positions[:, None, :] - np.asarray(centres, dtype=float)[None, :, :]
    D = np.exp(-0.5 * (diff**2).sum(axis=2) / width**2) + 1e-3
    W = np.random.default_rng(seed).random((D.shape[1], D.shape[0])) + 0.1
    return FactorPair(D, W)


def dense_higher(P_II, P_IF, access, log_m, temperature=1.0):
    """(E12-E16) with explicit inverses: rows [subtasks | frontier] and accumulated reward."""
    norm = 1.0 / (1.0 + access.sum(axis=1))
    R_II, R_IF, R_IT = norm[:, None] * P_II, norm * P_IF, norm[:, None] * access
    F = np.linalg.inv(np.eye(len(norm)) - R_II)
    flows = R_IT.T @ F @ np.column_stack([R_IT, R_IF])
    flows = flows / flows.sum(axis=1, keepdims=True)
    reward = (R_IT.T @ F @ (log_m * temperature)) / R_IT.sum(axis=0)
    return flows[:, :-1], flows[:, -1], np.clip(reward, -50.0, 0.0)


@pytest.fixture(scope="module")
def chain():
    """A 12-state corridor whose last state is never seen: it is the frontier (real boundary)."""
    n = 12
    P = corridor_passive(n)
    states = np.arange(n - 1)
    factors = bump_factors(states[:, None], [[1.0], [5.0], [9.0]])
    return P, states, factors


# --------------------------------------------------- layer 0 (docs/algorithm.md, section 6.1)
def test_base_layer_matches_dense_first_exit_solves(chain) -> None:
    P, states, _ = chain
    cfg = OnlineConfig(state_reward=-0.3, boundary_mass=0.1, frontier_optimism=0.7)
    model = build_base_layer(P, states, cfg)
    dense = P.toarray()
    P_II, P_IF = dense[np.ix_(states, states)], dense[states, -1]
    np.testing.assert_array_equal(model.states, states)
    np.testing.assert_allclose(model.interior_dynamics.toarray(), P_II, rtol=0, atol=0)
    np.testing.assert_allclose(model.frontier_mass, P_IF, atol=1e-15)
    assert model.frontier_mass[-1] == pytest.approx(1 / 3) and model.frontier_mass[:-1].max() == 0
    m = np.exp(np.full(states.size, -0.3))
    np.testing.assert_allclose(model.exponentiated_reward, m, rtol=1e-15)
    eps = 0.1
    system = np.linalg.inv(np.eye(states.size) - (m / (1 + eps))[:, None] * P_II)
    copies = system @ np.diag(m * eps / (1 + eps))  # (E11): one virtual copy per state
    frontier = system @ (m * P_IF * 0.7 / (1 + eps))
    np.testing.assert_allclose(dense_copy_basis(model), copies, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(model.frontier_desirability, frontier, rtol=1e-12, atol=1e-15)
    w = np.random.default_rng(2).random(states.size)
    np.testing.assert_allclose(
        layer_desirability(model, w), copies @ w + frontier, rtol=1e-12, atol=1e-15
    )


def test_base_layer_on_seen_states_of_rooms_sends_unseen_mass_to_the_frontier() -> None:
    layout = GridLayout.from_rooms_corridor(4, 3)
    P = layout.passive_dynamics()
    seen = np.array([13, 1, 2, 14, 25, 26, 12, 0])  # first-seen order, not sorted
    model = build_base_layer(P, seen, OnlineConfig())
    dense = P.toarray()
    np.testing.assert_array_equal(model.states, seen)
    np.testing.assert_array_equal(model.interior_dynamics.toarray(), dense[np.ix_(seen, seen)])
    unseen = np.setdiff1d(np.arange(P.shape[0]), seen)
    np.testing.assert_allclose(model.frontier_mass, dense[np.ix_(seen, unseen)].sum(axis=1))
    np.testing.assert_allclose(
        model.interior_dynamics.sum(axis=1) + model.frontier_mass, 1.0, atol=1e-15
    )


# -------------------------------------------------- exactness (docs/algorithm.md, section 6.5)
@pytest.mark.parametrize("reward", ["accumulated", "constant"])
def test_higher_layer_equals_the_dense_construction(chain, reward) -> None:
    P, states, factors = chain
    cfg = OnlineConfig(higher_reward=reward, higher_cost=0.7, access_scale=0.2, state_reward=-0.1)
    model = build_base_layer(P, states, cfg)
    higher = build_higher_layer(model, factors, cfg, subtask_ids=np.array([7, 8, 9]))
    dense = P.toarray()
    access = 0.2 * factors.subtask_factor / factors.subtask_factor.max()
    np.testing.assert_allclose(access_matrix(factors, cfg), access, rtol=1e-15)
    R_TT, R_TF, r = dense_higher(
        dense[np.ix_(states, states)], dense[states, -1], access, np.full(states.size, -0.1)
    )
    assert higher.layer == 1
    np.testing.assert_array_equal(higher.states, [7, 8, 9])
    np.testing.assert_allclose(np.asarray(higher.interior_dynamics), R_TT, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(higher.frontier_mass, R_TF, rtol=1e-12, atol=1e-15)
    expected = r if reward == "accumulated" else np.full(3, -0.7)
    np.testing.assert_allclose(np.log(higher.exponentiated_reward), expected, rtol=1e-12)
    # The subtask nearest the frontier leaks most into it.
    assert np.argmax(higher.frontier_mass) == 2 and higher.frontier_mass[0] < 0.01


def test_higher_layer_equals_the_offline_hierarchy(chain) -> None:
    """Buffer None, all interior states seen, fixed factors == mlmdp_marl.hierarchy."""
    P, states, factors = chain
    cfg = OnlineConfig(higher_reward="accumulated", state_reward=-0.2)
    model = build_base_layer(P, states, cfg)
    online = build_higher_layer(model, factors, cfg, subtask_ids=np.arange(3))
    reward = np.full(P.shape[0], -0.2)
    reward[-1] = 0.0
    lmdp = LMDP(P, reward, np.array([P.shape[0] - 1]), 1.0)
    layer = augment_layer(lmdp, access_matrix(factors, cfg))
    flows = first_exit_flows(layer)
    np.testing.assert_allclose(
        flows.subtask_to_subtask.sum(1) + flows.subtask_to_boundary.sum(1),
        flows.start_mass,
        rtol=1e-12,
    )  # stack identity
    offline = higher_layer_lmdp(layer, higher_layer_reward="expected", flows=flows)
    dyn = offline.passive_dynamics.toarray()
    np.testing.assert_allclose(np.asarray(online.interior_dynamics), dyn[:3, :3], atol=1e-13)
    np.testing.assert_allclose(online.frontier_mass, dyn[:3, 3], atol=1e-13)
    np.testing.assert_allclose(
        np.log(online.exponentiated_reward), offline.state_reward[:3], rtol=1e-12
    )


def test_buffer_of_every_state_is_the_full_estimate(chain) -> None:
    P, states, factors = chain
    cfg = OnlineConfig()
    model = build_base_layer(P, states, cfg)
    full = build_higher_layer(model, factors, cfg, subtask_ids=np.arange(3))
    shuffled = np.random.default_rng(0).permutation(np.repeat(states, 3))  # repeats, any order
    buffered = build_higher_layer(
        model, factors, cfg, subtask_ids=np.arange(3), buffer_states=shuffled
    )
    np.testing.assert_allclose(
        np.asarray(buffered.interior_dynamics), np.asarray(full.interior_dynamics), atol=1e-14
    )
    np.testing.assert_allclose(buffered.frontier_mass, full.frontier_mass, atol=1e-14)


def test_buffer_without_a_subtasks_start_mass_gives_a_uniform_row() -> None:
    P = corridor_passive(30)
    states = np.arange(29)
    factors = FactorPair(
        np.column_stack([(states < 10) * 1.0, (states >= 20) * 1.0]), np.ones((2, 29))
    )
    cfg = OnlineConfig()
    model = build_base_layer(P, states, cfg)
    higher = build_higher_layer(
        model, factors, cfg, subtask_ids=np.arange(2), buffer_states=np.arange(12)
    )
    dyn = np.asarray(higher.interior_dynamics)
    # no estimate yet: uniform (the paper's section 3.1)
    np.testing.assert_allclose(dyn[1], [0.5, 0.5])
    assert higher.frontier_mass[1] == 0.0
    assert dyn[0].sum() + higher.frontier_mass[0] == pytest.approx(1.0, abs=1e-12)
    assert dyn[0, 0] > 0.5  # its own room's access dominates


def test_buffer_estimate_converges_as_the_walk_covers_the_layer(capsys) -> None:
    """Plug-in estimate (docs/algorithm.md, section 6.5) on the random walk's support -> full
    estimate (exact at coverage)."""
    layout = GridLayout.from_rooms_corridor(4, 5)
    P = layout.passive_dynamics()
    states = np.arange(P.shape[0])
    cells = np.array([layout.cell_of(s) for s in states])
    centres = cells[np.random.default_rng(1).choice(states.size, 8, replace=False)]
    factors = bump_factors(cells, centres)
    cfg = OnlineConfig(higher_reward="accumulated")
    model = build_base_layer(P, states, cfg)
    full = build_higher_layer(model, factors, cfg, subtask_ids=np.arange(8))
    sizes = [100, 400, 1600, 6400]
    max_err, mean_err = np.zeros(len(sizes)), np.zeros(len(sizes))
    for seed in range(4):  # four independent walks, errors averaged
        stream = random_walk_stream(P, ["a"], layout.state_of(2, 2), sizes[-1], seed=seed)
        walk = np.array([step[0][1].state for step in stream])
        assert np.unique(walk).size == states.size  # each walk covers the layer by the end
        for i, n in enumerate(sizes):
            est = build_higher_layer(
                model, factors, cfg, subtask_ids=np.arange(8), buffer_states=walk[:n]
            )
            diff = np.abs(np.asarray(est.interior_dynamics) - np.asarray(full.interior_dynamics))
            diff = np.hstack([diff, np.abs(est.frontier_mass - full.frontier_mass)[:, None]])
            max_err[i] += diff.max() / 4
            mean_err[i] += diff.mean() / 4
    assert max_err[-1] < 1e-12 and mean_err[-1] < 1e-12  # exact once every state is in the buffer
    assert np.all(np.diff(max_err) < 0) and np.all(np.diff(mean_err) < 0)
    assert max_err[0] > 0.3 and mean_err[2] < 0.5 * mean_err[0]
    slope = np.polyfit(np.log(sizes[:3]), np.log(mean_err[:3]), 1)[0]
    with capsys.disabled():
        print(
            f"\n[buffer estimate] n={sizes} max-abs={np.round(max_err, 4).tolist()} "
            f"mean-abs={np.round(mean_err, 5).tolist()} log-log slope of mean-abs={slope:.2f}"
        )
    assert slope < -0.3


# --------------------------------------------------- genesis (docs/algorithm.md, section 6.2)
def test_rows_of_every_layer_and_the_frontier_sum_to_one_after_every_commit() -> None:
    env = rooms_env(n_agents=3)
    passive, moves, agents = env_tables(env)
    # the birth blocks' seeding (subtask_partition "none"), whose first factors are checked
    cfg = OnlineConfig(genesis_factors=(3, 2), nmf_interval=15, subtask_partition="none")
    library = SharedTaskLibrary(passive, moves, cfg, agents=agents)
    stream = random_walk_stream(passive, agents, env.unwrapped.layout.state_of(1, 5), 150, 3)
    first_factors_seen, layers_seen = False, set()
    for step in stream:
        feed(library, [step])
        view = library.view()
        for index, model in enumerate(view.layers):
            dyn = model.interior_dynamics
            rows = np.asarray(dyn.sum(axis=1)).ravel()
            np.testing.assert_allclose(rows + model.frontier_mass, 1.0, atol=1e-12)
            assert np.all(model.frontier_mass >= 0) and np.all(model.frontier_desirability >= 0)
            layers_seen.add(index)
        with_subtasks = [f for f in view.factors if f.n_subtasks]
        if with_subtasks and not first_factors_seen:
            first_factors_seen = True  # section 6.3: the very first factors are all ones ...
            D = with_subtasks[0].subtask_factor
            expected = np.ones(D.shape)
            for j in range(D.shape[1]):  # ... but for each subtask's birth block (grow_factors)
                expected[j * 3 : (j + 1) * 3, j] = BIRTH_BOOST
            np.testing.assert_array_equal(D, expected)
            assert np.all(with_subtasks[0].mixing_factor == 1.0)
        for layer, f in enumerate(view.factors):
            assert f.subtask_factor.shape == (view.layers[layer].n_interior, f.n_subtasks)
            assert f.mixing_factor.shape == (f.n_subtasks, view.layers[layer].n_interior)
            assert np.all(f.subtask_factor >= 0) and np.all(np.isfinite(f.subtask_factor))
    assert first_factors_seen and layers_seen == {0, 1, 2}


def test_grow_factors_initialises_new_rows_and_subtasks_with_means() -> None:
    first = grow_factors(None, 5, 1)
    np.testing.assert_array_equal(first.subtask_factor, np.ones((5, 1)))
    np.testing.assert_array_equal(first.mixing_factor, np.ones((1, 5)))
    empty = grow_factors(None, 4, 0)
    assert empty.subtask_factor.shape == (4, 0) and empty.mixing_factor.shape == (0, 4)
    assert grow_factors(empty, 6, 2).subtask_factor.tolist() == np.ones((6, 2)).tolist()
    rng = np.random.default_rng(0)
    D, W = rng.random((4, 3)), rng.random((3, 4))
    grown = grow_factors(FactorPair(D, W), 6, 3)  # two new states, no new subtask
    np.testing.assert_array_equal(grown.subtask_factor[:4], D)
    np.testing.assert_allclose(grown.subtask_factor[4:], np.tile(D.mean(axis=0), (2, 1)))
    np.testing.assert_array_equal(grown.mixing_factor[:, :4], W)
    np.testing.assert_allclose(grown.mixing_factor[:, 4:], np.tile(W.mean(axis=1)[:, None], 2))
    born = grow_factors(FactorPair(D, W), 5, 4)  # one new state and one new subtask
    D5 = np.vstack([D, D.mean(axis=0)])
    np.testing.assert_allclose(born.subtask_factor[:, :3], D5)
    np.testing.assert_allclose(born.subtask_factor[:, 3], D5.mean(axis=1))  # documented rule
    W5 = np.hstack([W, W.mean(axis=1, keepdims=True)])
    np.testing.assert_allclose(born.mixing_factor[3], W5.mean(axis=0))
    with pytest.raises(ValueError, match="grow"):
        grow_factors(FactorPair(D, W), 3, 3)
    with pytest.raises(ValueError, match="grow"):
        grow_factors(FactorPair(D, W), 4, 2)
    assert D.shape == (4, 3)  # inputs untouched


# --------------------------------------------- novelty sign (docs/algorithm.md, section 6.6)
def exploration_row(counts, state, sharpness=3.0, seen=None):
    n = len(counts)
    P = corridor_passive(n)
    seen = np.arange(n) if seen is None else np.asarray(seen)
    model = build_base_layer(P, seen, OnlineConfig())
    z = layer_desirability(
        model, np.exp(novelty_row(np.asarray(counts, dtype=float)[seen], sharpness))
    )
    lo, hi = P.indptr[state], P.indptr[state + 1]
    targets = P.indices[lo:hi]
    local = {int(s): i for i, s in enumerate(seen)}
    z_next = np.array([z[local[t]] if t in local else 1.0 for t in targets])
    return dict(zip(targets.tolist(), controlled_row(P.data[lo:hi], z_next).tolist(), strict=True))


@pytest.mark.parametrize("sharpness", [0.3, 1.0, 3.0])
def test_exploration_prefers_the_less_visited_side(sharpness) -> None:
    counts = np.arange(10, 0, -1).astype(float)  # decreasing to the right
    row = exploration_row(counts, 5, sharpness)
    assert sum(row.values()) == pytest.approx(1.0, abs=1e-12)
    assert row[6] > row[4]
    mirrored = exploration_row(counts[::-1], 4, sharpness)
    assert mirrored[3] > mirrored[5]
    assert mirrored[3] == pytest.approx(row[6], rel=1e-9)  # the chain is symmetric
    flat = exploration_row(np.ones(10), 5, sharpness)
    assert flat[6] == pytest.approx(flat[4], rel=1e-12)


def test_unseen_neighbours_are_optimistic_frontier() -> None:
    counts = np.zeros(10)
    row = exploration_row(counts, 5, seen=np.arange(6))  # 6 .. 9 not seen yet
    assert row[6] > row[4] and row[6] > row[5]


def test_forager_exploration_sign_through_the_library() -> None:
    """The novelty sign with the HierarchicalForager: shared counts decreasing to the right."""
    from envs import corridor_v0
    from mlmdp_marl.agents import ForagerConfig, HierarchicalForager
    from mlmdp_marl.experience import Experience

    env = corridor_v0.parallel_env(n_states=10)
    passive, moves, _ = env_tables(env)
    cfg = OnlineConfig(genesis_factors=(25, 5), refresh_interval=1)
    library = SharedTaskLibrary(passive, moves, cfg, agents=["forager_0"])
    for state in range(10):  # visits 10, 9, ..., 1 from left to right
        for _ in range(10 - state):
            library.record("forager_0", Experience(state, state, 0.0))
    library.commit()
    view = library.view()
    np.testing.assert_array_equal(view.shared_counts, np.arange(10, 0, -1))
    forager = HierarchicalForager(
        "forager_0", 10, condition="explore", config=ForagerConfig(count_scope="shared"), rng=0
    )
    actions = np.array([forager.act(np.int64(5), view) for _ in range(4000)])
    right, left = np.mean(actions == 4), np.mean(actions == 3)
    se = math.sqrt((right + left) / 4000)
    assert right - left > 4 * se, (right, left)


# ------------------------------------------------ online NMF (docs/algorithm.md, section 6.4)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refine_factors_never_increases_the_kl_divergence(seed) -> None:
    rng = np.random.default_rng(seed)
    target = rng.random((30, 30)) ** 3
    target[rng.random((30, 30)) < 0.3] = 0.0
    factors = FactorPair(rng.random((30, 4)) + 0.1, rng.random((4, 30)) + 0.1)
    D0 = factors.subtask_factor.copy()
    values = [kl_divergence(target, factors.subtask_factor, factors.mixing_factor)]
    for _ in range(60):
        factors = refine_factors(target, factors, 1)
        values.append(kl_divergence(target, factors.subtask_factor, factors.mixing_factor))
    diffs = np.diff(values)
    assert np.all(diffs <= 1e-10 * max(1.0, abs(values[0]))), diffs.max()
    assert values[-1] < 0.8 * values[0]
    assert np.all(factors.subtask_factor >= 0) and np.all(factors.mixing_factor >= 0)
    ten = refine_factors(target, FactorPair(D0, np.array(factors.mixing_factor)), 10)
    assert np.all(np.isfinite(ten.subtask_factor))


def test_refine_factors_on_a_copy_basis_and_without_subtasks() -> None:
    layout = GridLayout.from_rooms_corridor(4, 3)
    model = build_base_layer(layout.passive_dynamics(), np.arange(39), OnlineConfig())
    target = dense_copy_basis(model)
    factors = grow_factors(None, 39, 4)
    factors = FactorPair(
        factors.subtask_factor * np.random.default_rng(0).uniform(0.5, 1.5, (39, 4)),
        factors.mixing_factor,
    )
    D_in = factors.subtask_factor.copy()
    values = []
    for _ in range(30):
        values.append(kl_divergence(target, factors.subtask_factor, factors.mixing_factor))
        factors = refine_factors(target, factors, 2)
    assert np.all(np.diff(values) <= 1e-12 * values[0])
    assert not np.shares_memory(factors.subtask_factor, D_in)
    none = refine_factors(target, grow_factors(None, 39, 0), 5)
    assert none.n_subtasks == 0


# ----------------------------------------------------------------------------- mixture basis
def test_subtask_basis_matches_the_dense_solve(chain) -> None:
    P, states, factors = chain
    cfg = OnlineConfig(access_scale=0.3)
    model = build_base_layer(P, states, cfg)
    basis = subtask_basis(model, factors, cfg)
    access = access_matrix(factors, cfg)
    norm = 1.0 / (1.0 + access.sum(axis=1))
    m = model.exponentiated_reward
    R_II = norm[:, None] * P.toarray()[np.ix_(states, states)]
    expected = np.linalg.solve(
        np.eye(states.size) - m[:, None] * R_II, (m * norm)[:, None] * access
    )
    np.testing.assert_allclose(basis, expected, rtol=1e-12, atol=1e-15)
    assert basis.shape == (states.size, 3)
    assert np.argmax(basis[0]) == 0 and np.argmax(basis[-1]) == 2


# ----------------------------------------------------------------------------- config
GOOD = OnlineConfig()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("temperature", 0.0),
        ("temperature", float("nan")),
        ("temperature", True),
        ("boundary_mass", -0.1),
        ("higher_cost", float("inf")),
        ("frontier_optimism", 0),
        ("access_scale", 0.0),
        ("access_scale", 1.5),
        ("access_scale", float("nan")),
        ("state_reward", 0.5),
        ("state_reward", float("-inf")),
        ("birth_boost", 0.5),
        ("birth_boost", float("inf")),
        ("birth_boost", True),
        ("genesis_factors", (0, 5)),
        ("genesis_factors", (2.5,)),
        ("genesis_factors", (True, 3)),
        ("higher_reward", "expected"),
        ("mixture_basis", "yes"),
        ("refresh_growth", -1.0),
        ("refresh_interval", 0),
        ("nmf_interval", 2.5),
        ("nmf_iterations", True),
        ("higher_interval", -3),
        ("nmf_interval_max", 0),
        ("buffer_size", 0),
        ("buffer_size", 2.5),
    ],
)
def test_online_config_rejects_bad_values_naming_the_field(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        OnlineConfig(**{field: value})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("refresh_interval", float("inf")),
        ("buffer_size", float("inf")),
        ("genesis_factors", (float("inf"),)),
        ("nmf_interval", float("nan")),
        ("buffer_size", True),
    ],
)
def test_online_config_rejects_non_finite_and_bool_values(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        OnlineConfig(**{field: value})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("novelty_sharpness", -1.0),
        ("higher_novelty_sharpness", float("nan")),
        ("instruction_sharpness", float("inf")),
        ("instruction_scale", -0.5),
        ("passive_weight", 1.5),
        ("passive_weight", -0.1),
        ("passive_weight", True),
        ("mixture_weights", (1.0, 1.0)),
        ("mixture_weights", (0.0, 0.0, 0.0)),
        ("mixture_weights", (1.0, -1.0, 1.0)),
        ("mixture_weights", (float("nan"), 1.0, 1.0)),
        ("mixture_weights", (float("inf"), 1.0, 1.0)),
        ("mixture_weights", "abc"),
        ("hierarchy", "flat"),
        ("count_scope", "global"),
        ("recompose_interval", -3),
        ("recompose_interval", 2.5),
        ("recompose_interval", True),
    ],
)
def test_forager_config_rejects_bad_values_naming_the_field(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        ForagerConfig(**{field: value})


def test_forager_config_round_trips_and_settings_split_by_field() -> None:
    behaviour = ForagerConfig(mixture_weights=[1, 2, 3], recompose_interval=4.0)
    assert behaviour.mixture_weights == (1.0, 2.0, 3.0) and behaviour.recompose_interval == 4
    assert ForagerConfig.from_dict(behaviour.to_dict()) == behaviour
    with pytest.raises(ValueError, match="bogus"):
        ForagerConfig.from_dict({"bogus": 1})
    library, forager = split_settings(
        {"state_reward": -0.3, "novelty_sharpness": 100.0, "hierarchy": "mixture"}
    )
    assert library == OnlineConfig(state_reward=-0.3, mixture_basis=True)
    assert forager == ForagerConfig(novelty_sharpness=100.0, hierarchy="mixture")
    # a schema-2 style flat dict: higher_interval was both the library's and the forager's
    library, forager = split_settings({"higher_interval": 7}, legacy=True)
    assert library.higher_interval == 7 and forager.recompose_interval == 7
    library, forager = split_settings({"higher_interval": 7})  # the library's alone
    assert library.higher_interval == 7 and forager.recompose_interval == 10
    with pytest.raises(ValueError, match="bogus"):
        split_settings({"bogus": 1})


def test_online_config_round_trips_and_normalises() -> None:
    cfg = OnlineConfig(genesis_factors=[4, 4, 4], buffer_size=500)
    assert cfg.genesis_factors == (4, 4, 4) and cfg.n_layers == 4
    assert OnlineConfig.from_dict(cfg.to_dict()) == cfg
    assert OnlineConfig.from_dict(GOOD.to_dict()) == GOOD
    with pytest.raises(ValueError, match="bogus"):
        OnlineConfig.from_dict({**GOOD.to_dict(), "bogus": 1})
    with pytest.raises(AttributeError):
        cfg.temperature = 2.0


def test_grow_factors_boosts_each_new_subtask_on_its_birth_block() -> None:
    first = grow_factors(None, 7, 2, birth_block=3)
    expected = np.ones((7, 2))
    expected[0:3, 0] = expected[3:6, 1] = BIRTH_BOOST
    np.testing.assert_array_equal(first.subtask_factor, expected)
    np.testing.assert_array_equal(first.mixing_factor, np.ones((2, 7)))
    grown = grow_factors(first, 10, 3, birth_block=3)  # subtask 2 was born by rows 6..8
    mean_column = first.subtask_factor.mean(axis=1)
    assert grown.subtask_factor[0, 2] == pytest.approx(mean_column[0])
    assert grown.subtask_factor[6, 2] == pytest.approx(BIRTH_BOOST * first.subtask_factor[6].mean())
    np.testing.assert_array_equal(grown.subtask_factor[:7, :2], first.subtask_factor)
    unchanged = grow_factors(first, 9, 2, birth_block=3)  # no new subtask: no boost
    np.testing.assert_array_equal(unchanged.subtask_factor[:7], first.subtask_factor)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="birth_block"):
            grow_factors(None, 7, 2, birth_block=bad)


def test_online_subtasks_are_never_duplicates() -> None:
    """With the mean rule alone, subtasks born while the others are equal stay equal forever."""
    env = rooms_env(n_agents=1)
    passive, moves, agents = env_tables(env)
    library = SharedTaskLibrary(passive, moves, OnlineConfig(genesis_factors=(5, 3)), agents=agents)
    stream = random_walk_stream(passive, agents, env.unwrapped.layout.state_of(1, 5), 2000, 4)
    for step in stream:
        feed(library, [step])
    D = np.asarray(library.view().factors[0].subtask_factor)
    assert D.shape[1] >= 4
    gaps = [np.abs(D[:, i] - D[:, j]).max() for i in range(D.shape[1]) for j in range(i)]
    assert min(gaps) > 1e-6 * D.max()
