"""Subtask discovery by NMF (Earle et al. 2018; the four-rooms check of room purity)."""

from __future__ import annotations

import numpy as np
import pytest

from mlmdp_marl.gridworld import (
    FOUR_ROOMS_MAP,
    corridor_of_rooms_map,
    grid_lmdp,
    grid_passive_dynamics,
    room_labels,
)
from mlmdp_marl.nmf import (
    NMFOptions,
    SubtaskFactors,
    closed_full_basis_block,
    discover_subtasks,
    full_basis_block,
    kl_divergence,
    multiplicative_update_nmf,
    subtask_access,
)


@pytest.fixture(scope="module")
def four_rooms_basis() -> tuple[np.ndarray, np.ndarray]:
    """Fixture: 104 free cells, r_i = -0.1, eps_b = 0.05, no real boundary."""
    passive, cells = grid_passive_dynamics(FOUR_ROOMS_MAP)
    assert len(cells) == 104
    Z = closed_full_basis_block(passive, np.full(len(cells), -0.1), boundary_mass=0.05)
    return Z, room_labels(FOUR_ROOMS_MAP)


@pytest.fixture(scope="module")
def corridor_basis() -> tuple[np.ndarray, np.ndarray]:
    text_map = corridor_of_rooms_map(20, 5)
    lmdp, _ = grid_lmdp(text_map, goal_cells=[(2, 116)])
    assert lmdp.n_states == 519
    return full_basis_block(lmdp), room_labels(text_map)[lmdp.interior_states]


def room_masses(D: np.ndarray, labels: np.ndarray, n_rooms: int) -> np.ndarray:
    """Share of each factor's mass in each room, shape (k, n_rooms) (doors count in no room)."""
    per_room = np.stack([D[labels == r].sum(axis=0) for r in range(n_rooms)], axis=1)
    return per_room / D.sum(axis=0)[:, None]


def room_purity(D: np.ndarray, labels: np.ndarray, n_rooms: int) -> np.ndarray:
    """Per room, the share of its cells whose argmax factor is the room's majority factor."""
    argmax = D.argmax(axis=1)
    return np.array(
        [np.bincount(argmax[labels == r]).max() / np.sum(labels == r) for r in range(n_rooms)]
    )


def test_kl_divergence_non_increasing_under_multiplicative_updates(four_rooms_basis) -> None:
    Z, _ = four_rooms_basis
    *_, history = multiplicative_update_nmf(
        Z, 4, seed=3, n_restarts=1, max_iter=300, record_history=True
    )
    assert history.size == 300
    assert np.all(np.diff(history) <= 1e-9 * history[0])


def test_kl_divergence_is_zero_for_an_exact_factorisation() -> None:
    rng = np.random.default_rng(0)
    D, W = rng.random((6, 2)), rng.random((2, 5))
    assert abs(kl_divergence(D @ W, D, W)) < 1e-12
    assert kl_divergence(D @ W, D, 2 * W) > 0


@pytest.mark.parametrize(
    "options",
    [
        NMFOptions(),
        NMFOptions(init="random", n_restarts=5, max_iter=1000, tol=0.0),
        NMFOptions(init="nndsvda"),
        NMFOptions(solver="numpy", n_restarts=5, max_iter=1000, tol=0.0),
    ],
    ids=["sklearn-columns", "sklearn-random-5x1000", "sklearn-nndsvda", "numpy-columns-5x1000"],
)
def test_four_rooms_factors_are_rooms(four_rooms_basis, options: NMFOptions) -> None:
    """Every factor holds >= 0.85 of its mass in one room; room purity >= 0.95."""
    Z, labels = four_rooms_basis
    factors = discover_subtasks(Z, 4, options=options)
    D = factors.subtask_desirability
    masses = room_masses(D, labels, 4)
    assert masses.max(axis=1).min() >= 0.85
    assert sorted(masses.argmax(axis=1)) == [0, 1, 2, 3]
    assert room_purity(D, labels, 4).min() >= 0.95


def test_corridor_of_rooms_one_factor_per_room(corridor_basis) -> None:
    """The 20-room corridor with k = 20, each factor concentrated in one room."""
    Z, labels = corridor_basis
    factors = discover_subtasks(Z, 20, options=NMFOptions(max_iter=300))
    masses = room_masses(factors.subtask_desirability, labels, 20)
    assert masses.max(axis=1).min() >= 0.85
    # one factor per room; centroid order makes factor r the r-th room from the left
    np.testing.assert_array_equal(masses.argmax(axis=1), np.arange(20))


def test_sklearn_and_numpy_reach_the_same_divergence(four_rooms_basis) -> None:
    Z, _ = four_rooms_basis
    a = discover_subtasks(Z, 4, options=NMFOptions(max_iter=2000, tol=0.0, n_restarts=1))
    b = discover_subtasks(
        Z, 4, options=NMFOptions(solver="numpy", max_iter=2000, tol=0.0, n_restarts=1)
    )
    assert abs(a.divergence - b.divergence) <= 1e-3 * b.divergence
    assert a.divergence == pytest.approx(
        kl_divergence(Z, a.subtask_desirability, a.task_weights), rel=1e-9
    )


@pytest.mark.parametrize("solver", ["sklearn", "numpy"])
def test_deterministic_given_seed(four_rooms_basis, solver: str) -> None:
    Z, _ = four_rooms_basis
    options = NMFOptions(solver=solver, init="random", n_restarts=2, max_iter=100, seed=7)
    first = discover_subtasks(Z, 4, options=options)
    second = discover_subtasks(Z, 4, options=options)
    np.testing.assert_array_equal(first.subtask_desirability, second.subtask_desirability)
    np.testing.assert_array_equal(first.task_weights, second.task_weights)
    assert first.divergence == second.divergence
    other = discover_subtasks(
        Z, 4, options=NMFOptions(solver=solver, init="random", n_restarts=2, max_iter=100, seed=8)
    )
    assert not np.array_equal(first.subtask_desirability, other.subtask_desirability)


def test_normalisation_and_access(four_rooms_basis) -> None:
    """E19: D / max(D) with W rescaled (DW unchanged); access = alpha * D / max(D)."""
    Z, _ = four_rooms_basis
    factors = discover_subtasks(Z, 4)
    assert isinstance(factors, SubtaskFactors)
    assert factors.subtask_desirability.max() == 1.0
    assert factors.subtask_desirability.shape == (104, 4)
    assert factors.task_weights.shape == (4, 104)
    assert not factors.subtask_desirability.flags.writeable
    access = subtask_access(factors, alpha=0.2)
    np.testing.assert_allclose(access, 0.2 * factors.subtask_desirability)
    raw = 3.0 * factors.subtask_desirability
    np.testing.assert_allclose(subtask_access(raw, 0.05), 0.05 * factors.subtask_desirability)


@pytest.mark.parametrize("k", [0, -1, 105])
def test_rejects_bad_number_of_subtasks(four_rooms_basis, k: int) -> None:
    Z, _ = four_rooms_basis
    with pytest.raises(ValueError, match="n_subtasks"):
        discover_subtasks(Z, k)


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.5, float("nan")])
def test_rejects_alpha_outside_unit_interval(alpha: float) -> None:
    with pytest.raises(ValueError, match="alpha"):
        subtask_access(np.ones((3, 2)), alpha)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1e-3])
def test_rejects_non_finite_or_negative_basis(four_rooms_basis, bad: float) -> None:
    Z = np.array(four_rooms_basis[0])
    Z[3, 5] = bad
    with pytest.raises(ValueError, match="full_basis"):
        discover_subtasks(Z, 4)


def test_rejects_bad_options() -> None:
    with pytest.raises(ValueError, match="solver"):
        NMFOptions(solver="als")
    with pytest.raises(ValueError, match="init"):
        NMFOptions(init="svd")
    with pytest.raises(ValueError, match="nndsvda"):
        NMFOptions(solver="numpy", init="nndsvda")
    with pytest.raises(ValueError, match="n_restarts"):
        NMFOptions(n_restarts=0)
    with pytest.raises(ValueError, match="1-D|2-D"):
        discover_subtasks(np.ones(5), 1)
