"""The offline hierarchy (E12-E16 against Monte Carlo; stack identity; three layers)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from mlmdp_marl.gridworld import FOUR_ROOMS_MAP, corridor_of_rooms_map, grid_lmdp, room_labels
from mlmdp_marl.hierarchy import (
    HIGHER_REWARD_CLIP,
    Hierarchy,
    augment_layer,
    build_hierarchy,
    first_exit_flows,
    higher_layer_lmdp,
    membership_access,
)
from mlmdp_marl.lmdp import LMDP
from mlmdp_marl.nmf import NMFOptions
from mlmdp_marl.solve import optimal_policy


def chain_lmdp(n: int = 20, reward: float = -0.1) -> LMDP:
    """Lazy chain 0..n-1, uniform over stay/left/right; the two ends are boundary states."""
    rows, cols, vals = [], [], []
    for s in range(n):
        targets = [t for t in (s - 1, s, s + 1) if 0 <= t < n] if 0 < s < n - 1 else [s]
        rows += [s] * len(targets)
        cols += targets
        vals += [1.0 / len(targets)] * len(targets)
    P = sp.csr_array((vals, (rows, cols)), shape=(n, n))
    r = np.full(n, reward)
    r[[0, n - 1]] = 0.0
    return LMDP(P, r, [0, n - 1])


def gaussian_access(lmdp: LMDP, centres, width: float, alpha: float) -> np.ndarray:
    s = lmdp.interior_states[:, None].astype(float)
    bumps = np.exp(-0.5 * ((s - np.asarray(centres, float)[None, :]) / width) ** 2)
    return alpha * bumps / bumps.max()


@pytest.fixture(scope="module")
def chain_layer():
    lmdp = chain_lmdp()
    return augment_layer(lmdp, gaussian_access(lmdp, [4, 10, 15], 2.0, 0.1))


@pytest.fixture(scope="module")
def four_rooms():
    lmdp, cells = grid_lmdp(FOUR_ROOMS_MAP, goal_cells=[(11, 11)])
    return lmdp, cells


def monte_carlo_first_exit(layer, n_rollouts: int, rng: np.random.Generator):
    """Vectorised first-exit rollouts of the augmented passive chain from rho_t, for every t.

    Returns (exit counts of shape (k, n_subtasks + n_boundary), mean accumulated interior reward
    per subtask, its standard error).
    """
    aug = layer.augmented_lmdp
    P = aug.passive_dynamics.toarray()
    cumulative = np.cumsum(P, axis=1)
    k, n = layer.n_subtasks, aug.n_states
    exits = np.concatenate([layer.subtask_states, layer.lmdp.boundary_states])
    exit_slot = np.full(n, -1)
    exit_slot[exits] = np.arange(exits.size)
    reward = aug.state_reward
    counts = np.zeros((k, exits.size))
    means, errors = np.zeros(k), np.zeros(k)
    for t in range(k):
        start = layer.access_matrix[:, t] / layer.access_matrix[:, t].sum()
        state = layer.lmdp.interior_states[rng.choice(start.size, size=n_rollouts, p=start)]
        total = np.zeros(n_rollouts)
        active = np.ones(n_rollouts, dtype=bool)
        while active.any():
            idx = np.flatnonzero(active)
            total[idx] += reward[state[idx]]
            u = rng.random(idx.size)[:, None]
            state[idx] = np.minimum((cumulative[state[idx]] <= u).sum(axis=1), n - 1)
            active[idx] = exit_slot[state[idx]] < 0
        counts[t] = np.bincount(exit_slot[state], minlength=exits.size)
        means[t] = total.mean()
        errors[t] = total.std(ddof=1) / np.sqrt(n_rollouts)
    return counts, means, errors


def test_higher_layer_matches_monte_carlo(chain_layer) -> None:
    """E15 rows vs 20,000 first-exit rollouts from rho_t, every entry within 4 s.e."""
    n_rollouts = 20_000
    counts, mean_reward, reward_error = monte_carlo_first_exit(
        chain_layer, n_rollouts, np.random.default_rng(2024)
    )
    higher = higher_layer_lmdp(chain_layer)
    k = chain_layer.n_subtasks
    predicted = higher.passive_dynamics.toarray()[:k]
    empirical = counts / n_rollouts
    standard_error = np.sqrt(np.maximum(predicted * (1 - predicted), 1e-12) / n_rollouts)
    assert np.all(np.abs(empirical - predicted) <= 4 * standard_error + 1e-12)
    # E16: expected accumulated interior reward (no clip active here)
    flows = first_exit_flows(chain_layer)
    expected = (
        flows.expected_visits
        @ chain_layer.lmdp.state_reward[chain_layer.lmdp.interior_states]
        / flows.start_mass
    )
    np.testing.assert_allclose(higher.state_reward[:k], expected)
    assert np.all(np.abs(mean_reward - expected) <= 4 * reward_error)


def test_stack_identity(four_rooms) -> None:
    """Row sums of [R_TT, R_TB] equal the start masses (1e-12)."""
    lmdp, _ = four_rooms
    hierarchy = build_hierarchy(lmdp, [4])
    flows = first_exit_flows(hierarchy.layers[0])
    total = flows.subtask_to_subtask.sum(axis=1) + flows.subtask_to_boundary.sum(axis=1)
    np.testing.assert_allclose(total, flows.start_mass, rtol=1e-12, atol=0)


def test_flows_agree_with_a_dense_inverse(chain_layer) -> None:
    """The sparse transposed solve equals Rtil_IT^T inv(I - Rtil_II) Rtil_I* (test-only inverse)."""
    aug = chain_layer.augmented_lmdp
    P = aug.passive_dynamics.toarray()
    interior = aug.interior_states
    F = np.linalg.inv(np.eye(interior.size) - P[np.ix_(interior, interior)])
    R_IT = P[np.ix_(interior, chain_layer.subtask_states)]
    R_IB = P[np.ix_(interior, chain_layer.lmdp.boundary_states)]
    flows = first_exit_flows(chain_layer)
    np.testing.assert_allclose(flows.subtask_to_subtask, R_IT.T @ F @ R_IT, rtol=1e-10)
    np.testing.assert_allclose(flows.subtask_to_boundary, R_IT.T @ F @ R_IB, rtol=1e-10)
    np.testing.assert_allclose(flows.expected_visits, R_IT.T @ F, rtol=1e-10, atol=1e-15)


def test_augmented_layer(chain_layer) -> None:
    """E12 rows, absorbing subtask states, and a Q = I basis (E8)."""
    layer = chain_layer
    aug = layer.augmented_lmdp
    P = aug.passive_dynamics.toarray()
    lmdp = layer.lmdp
    interior = lmdp.interior_states
    np.testing.assert_allclose(P[interior].sum(axis=1), 1.0, rtol=0, atol=1e-14)
    scale = 1.0 / (1.0 + layer.access_matrix.sum(axis=1))
    np.testing.assert_allclose(
        P[np.ix_(interior, layer.subtask_states)], layer.access_matrix * scale[:, None], rtol=1e-14
    )
    np.testing.assert_allclose(
        P[np.ix_(interior, np.arange(lmdp.n_states))],
        lmdp.passive_dynamics.toarray()[interior] * scale[:, None],
        rtol=1e-14,
    )
    np.testing.assert_array_equal(layer.subtask_states, lmdp.n_states + np.arange(3))
    Z = layer.basis.desirability_basis
    assert Z.shape == (lmdp.n_states + 3, lmdp.n_boundary + 3)
    np.testing.assert_array_equal(Z[aug.boundary_states], np.eye(lmdp.n_boundary + 3))
    # E1 residual: z_I = M_I (Rtil_II z_I + Rtil_IB z_B) for every task
    m = np.exp(aug.state_reward[aug.interior_states])
    residual = Z[aug.interior_states] - m[:, None] * (P[aug.interior_states] @ Z)
    assert np.abs(residual).max() < 1e-14


def test_next_state_distribution_matches_optimal_policy(four_rooms) -> None:
    lmdp, _ = four_rooms
    hierarchy = build_hierarchy(lmdp, [4, 2])
    rng = np.random.default_rng(0)
    for layer in hierarchy.layers:
        subtask_reward = rng.normal(size=layer.n_subtasks)
        log_z = layer.log_desirability(None, subtask_reward)
        policy = optimal_policy(layer.augmented_lmdp, log_z)
        for state in layer.lmdp.interior_states:
            states, probabilities = hierarchy.next_state_distribution(
                layer.layer, int(state), None, subtask_reward
            )
            np.testing.assert_allclose(probabilities.sum(), 1.0, atol=1e-14)
            row = policy[[int(state)]].toarray().ravel()
            np.testing.assert_allclose(probabilities, row[states], rtol=1e-12, atol=1e-300)


def check_valid_layer_stack(hierarchy: Hierarchy) -> None:
    for lower, upper in zip(hierarchy.layers[:-1], hierarchy.layers[1:], strict=False):
        assert upper.lmdp.n_interior == lower.n_subtasks
        assert upper.lmdp.n_boundary == lower.lmdp.n_boundary
        np.testing.assert_array_equal(upper.default_boundary_reward, lower.default_boundary_reward)
        reward = upper.lmdp.state_reward[upper.lmdp.interior_states]
        assert np.all((reward >= HIGHER_REWARD_CLIP[0]) & (reward <= HIGHER_REWARD_CLIP[1]))
    for layer in hierarchy.layers:
        # re-validating through the constructor proves each is a valid LMDP
        for lmdp in (layer.lmdp, layer.augmented_lmdp):
            again = LMDP(
                lmdp.passive_dynamics, lmdp.state_reward, lmdp.boundary_states, lmdp.temperature
            )
            sums = np.asarray(again.passive_dynamics.sum(axis=1)).ravel()
            np.testing.assert_allclose(sums[again.interior_states], 1.0, atol=1e-12)
        assert np.all(np.isfinite(layer.basis.desirability_basis))
    assert hierarchy.layers[-1].n_subtasks == 0


def test_three_layer_corridor_of_rooms() -> None:
    """A three-layer stack (rooms given, then NMF) where every layer is a valid LMDP."""
    text_map = corridor_of_rooms_map(20, 5)
    lmdp, _ = grid_lmdp(text_map, goal_cells=[(2, 116)])
    labels = room_labels(text_map)[lmdp.interior_states]
    hierarchy = build_hierarchy(lmdp, [membership_access(labels, alpha=0.05), 4])
    assert hierarchy.n_layers == 3
    assert [layer.lmdp.n_states for layer in hierarchy.layers] == [519, 21, 5]
    check_valid_layer_stack(hierarchy)
    # the room layer moves between neighbouring rooms only (first exits through one door)
    P1 = hierarchy.layers[1].lmdp.passive_dynamics.toarray()[:20, :20]
    far = np.abs(np.subtract.outer(np.arange(20), np.arange(20))) > 1
    assert P1[far].max() < 0.01
    assert "n_subtasks=20" in repr(hierarchy)


def test_three_layer_nmf_four_rooms(four_rooms) -> None:
    lmdp, _ = four_rooms
    hierarchy = build_hierarchy(lmdp, [4, 2], nmf_options=NMFOptions(max_iter=300))
    check_valid_layer_stack(hierarchy)
    assert hierarchy.layers[0].subtask_factors.n_subtasks == 4


def test_constant_higher_reward(chain_layer) -> None:
    higher = higher_layer_lmdp(chain_layer, higher_layer_reward="constant")
    np.testing.assert_allclose(higher.state_reward[:3], -0.1)
    with pytest.raises(ValueError, match="higher_layer_reward"):
        higher_layer_lmdp(chain_layer, higher_layer_reward="sum")


def test_records_are_frozen(chain_layer) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        chain_layer.layer = 3
    with pytest.raises(ValueError):
        chain_layer.access_matrix[0, 0] = 1.0
    with pytest.raises(ValueError):
        chain_layer.subtask_states[0] = 1


def test_membership_access() -> None:
    access = membership_access(np.array([0, 1, -1, 1]), alpha=0.2)
    np.testing.assert_array_equal(access, [[0.2, 0], [0, 0.2], [0, 0], [0, 0.2]])
    with pytest.raises(ValueError, match="alpha"):
        membership_access(np.array([0, 1]), alpha=0.0)


@pytest.mark.parametrize(
    "access, match",
    [
        (np.ones((17, 2)), "access_matrix must have shape"),
        (np.ones((18,)), "access_matrix must have shape"),
        (np.ones((18, 21)), "at most n_states"),
        (-np.ones((18, 2)), "access_matrix must be non-negative"),
        (np.full((18, 2), np.nan), "access_matrix must be finite"),
        (np.column_stack([np.ones(18), np.zeros(18)]), "column 1 is all zero"),
    ],
    ids=["rows", "1-d", "too-many", "negative", "nan", "empty-column"],
)
def test_rejects_bad_access_matrix(access: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        augment_layer(chain_lmdp(), access)
    with pytest.raises(ValueError, match=match):
        build_hierarchy(chain_lmdp(), [access])


@pytest.mark.parametrize("k", [0, -2, 19])
def test_rejects_bad_number_of_subtasks(k: int) -> None:
    with pytest.raises(ValueError, match="n_subtasks"):
        build_hierarchy(chain_lmdp(), [k])


@pytest.mark.parametrize("alpha", [0.0, 1.01, -0.5])
def test_rejects_alpha_outside_unit_interval(alpha: float) -> None:
    with pytest.raises(ValueError, match="alpha"):
        build_hierarchy(chain_lmdp(), [3], alpha=alpha)


def test_rejects_bad_arguments(chain_layer) -> None:
    with pytest.raises(TypeError, match="lmdp"):
        build_hierarchy("map", [3])
    with pytest.raises(TypeError, match="subtasks"):
        build_hierarchy(chain_lmdp(), 3)
    with pytest.raises(ValueError, match="boundary_reward"):
        chain_layer.task_log_weights(np.zeros(3))
    with pytest.raises(ValueError, match="subtask_reward"):
        chain_layer.task_log_weights(None, np.zeros(2))
    with pytest.raises(ValueError, match="state"):
        chain_layer.next_state_distribution(99)
    hierarchy = Hierarchy((chain_layer,))
    with pytest.raises(ValueError, match="layer"):
        hierarchy.next_state_distribution(1, 3)


def test_plot_subtasks(four_rooms, tmp_path) -> None:
    """The documented one-call figure of the discovered subtasks (Fig. 3d-like heatmaps)."""
    pytest.importorskip("matplotlib")
    from mlmdp_marl.subtask_plots import plot_subtasks, subtask_images

    lmdp, cells = four_rooms
    hierarchy = build_hierarchy(lmdp, [4], nmf_options=NMFOptions(max_iter=100))
    images = subtask_images(hierarchy, cells, (13, 13))
    assert images.shape == (4, 13, 13)
    assert np.isnan(images[:, 0, 0]).all()  # walls are blank
    path = tmp_path / "subtasks.png"
    figure = plot_subtasks(hierarchy, cells, path, layout_shape=(13, 13))
    assert path.stat().st_size > 0 and len(figure.axes) >= 4
