"""Task bases, composition, task weights and the full basis (E8-E11).

References: dense numpy solves of Todorov's form of (E1), single-task solves of hand-built LMDPs,
hand-computed non-negative least squares, and the linearity/Jensen facts of docs/algorithm.md,
section 3.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lmdp_factories import (
    chain_lmdps,
    dense_desirability,
    grid_lmdps,
    lazy_corridor,
    random_chain,
    random_grid,
)

from mlmdp_marl import (
    LMDP,
    TaskBasis,
    TaskWeightFit,
    compose,
    compose_log,
    fit_task_weights,
    full_basis_lmdp,
    solve_desirability,
    solve_full_basis,
    solve_task_basis,
)
from mlmdp_marl.solve import factorize

PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _lmdp(seed: int = 0, n_boundary: int = 3) -> LMDP:
    return random_chain(
        24,
        np.random.default_rng(seed),
        n_boundary=n_boundary,
        long_range_edges=5,
        temperature=0.8,
    )


# --------------------------------------------------------------------------------------------
# Task basis (E8)
# --------------------------------------------------------------------------------------------


def test_identity_basis_columns_are_single_exit_solves():
    lmdp = _lmdp(0, n_boundary=4)
    basis = solve_task_basis(lmdp)
    assert isinstance(basis, TaskBasis) and basis.n_tasks == 4
    np.testing.assert_array_equal(basis.boundary_desirability_basis, np.eye(4))
    Z = basis.desirability_basis
    assert Z.shape == (lmdp.n_states, 4)
    np.testing.assert_array_equal(Z[lmdp.boundary_states], np.eye(4))
    np.testing.assert_allclose(Z, dense_desirability(lmdp, np.eye(4)), rtol=1e-12, atol=0)
    for j in range(4):
        # task j: reward 0 at exit j, -inf at the others
        exit_reward = np.full(4, -np.inf)
        exit_reward[j] = 0.0
        single = solve_desirability(lmdp.with_boundary_reward(exit_reward)).desirability
        np.testing.assert_allclose(Z[:, j], single, rtol=1e-12, atol=0)
    with np.errstate(divide="ignore"):
        np.testing.assert_array_equal(basis.log_desirability_basis, np.log(Z))


def test_non_identity_basis_and_factorization_reuse():
    lmdp = _lmdp(1)
    rng = np.random.default_rng(1)
    Q = rng.uniform(0.0, 2.0, size=(3, 5))
    factorization = factorize(lmdp)
    basis = solve_task_basis(lmdp, Q, factorization=factorization)
    np.testing.assert_allclose(
        basis.desirability_basis, dense_desirability(lmdp, Q), rtol=1e-12, atol=0
    )
    np.testing.assert_array_equal(basis.boundary_desirability_basis, Q)
    np.testing.assert_array_equal(basis.desirability_basis[lmdp.boundary_states], Q)


def test_task_basis_is_frozen_and_read_only():
    basis = solve_task_basis(_lmdp(2))
    with pytest.raises(dataclasses.FrozenInstanceError):
        basis.desirability_basis = None
    for array in (
        basis.boundary_desirability_basis,
        basis.desirability_basis,
        basis.log_desirability_basis,
    ):
        assert not array.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            array[0, 0] = 0.0
    assert repr(basis) == "TaskBasis(n_states=24, n_tasks=3)"


def test_input_basis_is_copied():
    lmdp = _lmdp(3)
    Q = np.eye(3)
    basis = solve_task_basis(lmdp, Q)
    Q[0, 0] = 5.0
    assert Q.flags.writeable and basis.boundary_desirability_basis[0, 0] == 1.0


# --------------------------------------------------------------------------------------------
# Composition (E9)
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_composition_equals_solving_the_blended_task(seed):
    lmdp = _lmdp(seed)
    rng = np.random.default_rng(100 + seed)
    Q = rng.uniform(0.0, 1.0, size=(3, 4))
    basis = solve_task_basis(lmdp, Q)
    w = rng.uniform(0.0, 3.0, size=4)
    w[rng.integers(4)] = 0.0
    direct = solve_desirability(lmdp, Q @ w).desirability
    composed = compose(basis, w)
    assert composed.shape == (lmdp.n_states,)
    np.testing.assert_allclose(composed, direct, rtol=1e-10, atol=0)
    with np.errstate(divide="ignore"):
        log_w = np.log(w)  # one weight is 0: log w = -inf drops that task
    np.testing.assert_allclose(compose_log(basis, log_w), np.log(direct), rtol=0, atol=1e-10)


def test_two_task_blend_holds_for_desirabilities_not_raw_rewards():
    lmdp = random_grid(5, 6, np.random.default_rng(4), n_boundary=3, temperature=0.7)
    lam = 0.7
    r1 = np.array([0.0, -2.0, -1.0])
    r2 = np.array([-3.0, 0.0, -0.5])
    a, b = 0.3, 0.7
    z1 = solve_desirability(lmdp.with_boundary_reward(r1)).desirability
    z2 = solve_desirability(lmdp.with_boundary_reward(r2)).desirability
    # exp(r3 / lambda) = a exp(r1 / lambda) + b exp(r2 / lambda)  =>  z3 = a z1 + b z2
    r3 = lam * np.log(a * np.exp(r1 / lam) + b * np.exp(r2 / lam))
    z3 = solve_desirability(lmdp.with_boundary_reward(r3)).desirability
    np.testing.assert_allclose(z3, a * z1 + b * z2, rtol=1e-10, atol=0)
    # the raw-reward blend is a different task, and (Jensen, a + b = 1) a less desirable one
    z_raw = solve_desirability(lmdp.with_boundary_reward(a * r1 + b * r2)).desirability
    relative = np.abs(z_raw - z3) / z3
    assert relative.max() > 1e-2
    assert relative[lmdp.interior_states].max() > 1e-2
    assert np.all(z_raw <= z3 * (1 + 1e-12))


def test_compose_log_is_shift_equivariant_beyond_float_range():
    lmdp = _lmdp(5)
    basis = solve_task_basis(lmdp)
    log_w = np.array([0.3, -1.2, 0.0])
    reference = compose_log(basis, log_w)
    np.testing.assert_allclose(reference, np.log(compose(basis, np.exp(log_w))), atol=1e-12)
    for shift in (900.0, -900.0):  # exp(+-900) is out of float64 range
        np.testing.assert_allclose(compose_log(basis, log_w + shift), reference + shift, atol=1e-9)


def test_compose_log_drops_minus_infinity_weights():
    lmdp = _lmdp(6)
    basis = solve_task_basis(lmdp)
    np.testing.assert_allclose(
        compose_log(basis, np.array([-np.inf, 0.0, -np.inf])),
        basis.log_desirability_basis[:, 1],
        atol=1e-14,
    )
    np.testing.assert_array_equal(compose(basis, [0.0, 0.0, 0.0]), np.zeros(lmdp.n_states))


# --------------------------------------------------------------------------------------------
# Task weights (E10)
# --------------------------------------------------------------------------------------------


def test_identity_basis_gives_exact_weights():
    lmdp = _lmdp(7)
    basis = solve_task_basis(lmdp)
    q = np.array([0.2, 1.0, 0.05])
    fit = fit_task_weights(basis, q)
    assert isinstance(fit, TaskWeightFit)
    np.testing.assert_array_equal(fit.task_weights, q)
    assert fit.residual == 0.0
    np.testing.assert_allclose(
        compose(basis, fit.task_weights), dense_desirability(lmdp, q), rtol=1e-12
    )


def test_weights_known_by_construction():
    lmdp = _lmdp(8)
    rng = np.random.default_rng(8)
    Q = rng.uniform(0.0, 1.0, size=(3, 2))  # full column rank
    w_true = np.array([0.7, 1.9])
    basis = solve_task_basis(lmdp, Q)
    fit = fit_task_weights(basis, Q @ w_true)
    np.testing.assert_allclose(fit.task_weights, w_true, rtol=1e-10)
    assert fit.residual < 1e-12
    np.testing.assert_allclose(
        compose(basis, fit.task_weights), dense_desirability(lmdp, Q @ w_true), rtol=1e-10
    )


@pytest.mark.parametrize(
    ("Q", "q", "weights", "residual"),
    [
        # an unreachable component: best w = (2, 3), residual = 5
        ([[1, 0], [0, 1], [0, 0]], [2, 3, 5], [2, 3], 5.0),
        # projection onto (1, 1, 0) and e_3: w = (2, 2), residual sqrt(2)
        ([[1, 0], [1, 0], [0, 1]], [1, 3, 2], [2, 2], math.sqrt(2)),
        # unconstrained least squares wants w = (-1, 1); NNLS gives (0, 1/2), residual sqrt(1/2)
        ([[1, 1], [0, 1], [0, 0]], [0, 1, 0], [0, 0.5], math.sqrt(0.5)),
        # a permuted identity is not the identity, yet exact
        ([[0, 1, 0], [0, 0, 1], [1, 0, 0]], [0.1, 0.2, 0.3], [0.3, 0.1, 0.2], 0.0),
    ],
    ids=["unreachable", "projection", "active-constraint", "permutation"],
)
def test_nonnegative_least_squares_by_hand(Q, q, weights, residual):
    lmdp = _lmdp(9)
    basis = solve_task_basis(lmdp, np.array(Q, dtype=float))
    fit = fit_task_weights(basis, np.array(q, dtype=float))
    np.testing.assert_allclose(fit.task_weights, weights, atol=1e-12)
    assert fit.residual == pytest.approx(residual, abs=1e-12)
    assert np.all(fit.task_weights >= 0)


# --------------------------------------------------------------------------------------------
# Full basis (E11)
# --------------------------------------------------------------------------------------------


def _hand_built_augmented(lmdp: LMDP, eps: float) -> np.ndarray:
    """Dense (E11): interior rows scaled by 1/(1+eps), mass eps/(1+eps) into the state's copy."""
    n, interior = lmdp.n_states, np.asarray(lmdp.interior_states)
    P = np.zeros((n + interior.size, n + interior.size))
    P[:n, :n] = lmdp.passive_dynamics.toarray()
    P[interior, :n] /= 1.0 + eps
    P[interior, n + np.arange(interior.size)] = eps / (1.0 + eps)
    P[lmdp.boundary_states] = 0.0  # boundary rows are ignored
    return P


@pytest.mark.parametrize("eps", [0.05, 0.3])
def test_full_basis_lmdp_structure(eps):
    lmdp = random_grid(3, 4, np.random.default_rng(10), n_boundary=2)
    augmented, copies = full_basis_lmdp(lmdp, boundary_mass=eps)
    n, n_i = lmdp.n_states, lmdp.n_interior
    assert augmented.n_states == n + n_i
    np.testing.assert_array_equal(copies, n + np.arange(n_i))
    np.testing.assert_array_equal(
        augmented.boundary_states, np.concatenate([lmdp.boundary_states, copies])
    )
    np.testing.assert_array_equal(augmented.interior_states, lmdp.interior_states)
    reward = np.asarray(augmented.state_reward)
    np.testing.assert_array_equal(reward[:n], lmdp.state_reward)
    np.testing.assert_array_equal(reward[copies], 0.0)
    assert augmented.temperature == lmdp.temperature
    P = augmented.passive_dynamics.toarray()
    expected = _hand_built_augmented(lmdp, eps)
    interior = lmdp.interior_states
    np.testing.assert_allclose(P[interior], expected[interior], rtol=1e-15, atol=0)
    np.testing.assert_allclose(P[interior][:, copies], np.eye(n_i) * eps / (1 + eps), rtol=1e-15)
    np.testing.assert_allclose(P[interior].sum(axis=1), 1.0, atol=1e-15)


def test_full_basis_default_mass_is_five_percent():
    lmdp = lazy_corridor(4)
    augmented, copies = full_basis_lmdp(lmdp)
    np.testing.assert_allclose(
        augmented.passive_dynamics.toarray()[lmdp.interior_states][:, copies],
        np.eye(4) * 0.05 / 1.05,
        rtol=1e-15,
    )


def test_full_basis_copy_columns_are_single_goal_solves():
    lmdp = random_grid(3, 4, np.random.default_rng(11), n_boundary=2, temperature=0.6)
    eps = 0.05
    basis, copy_task = solve_full_basis(lmdp, boundary_mass=eps)
    augmented, copies = full_basis_lmdp(lmdp, boundary_mass=eps)
    assert basis.lmdp.n_states == augmented.n_states
    np.testing.assert_array_equal(basis.boundary_desirability_basis, np.eye(augmented.n_boundary))
    # tasks: the original exits first, then the copies in interior order
    np.testing.assert_array_equal(basis.lmdp.boundary_states[copy_task], copies)
    np.testing.assert_array_equal(copy_task, lmdp.n_boundary + np.arange(lmdp.n_interior))
    P = _hand_built_augmented(lmdp, eps)
    n_aug = P.shape[0]
    reward = np.concatenate([np.asarray(lmdp.state_reward), np.zeros(lmdp.n_interior)])
    boundary = np.concatenate([lmdp.boundary_states, copies])
    for k, copy in enumerate(copies):
        goal_reward = reward.copy()
        goal_reward[boundary] = -np.inf
        goal_reward[copy] = 0.0
        single = LMDP(sp.csr_array(P), goal_reward, boundary, lmdp.temperature)
        expected = dense_desirability(single)
        assert expected.shape == (n_aug,)
        np.testing.assert_allclose(
            basis.desirability_basis[:, copy_task[k]], expected, rtol=1e-12, atol=0
        )
    # the N_i x N_i block that NMF factors: positive, largest on the diagonal
    block = basis.desirability_basis[lmdp.interior_states][:, copy_task]
    assert np.all(block > 0)
    np.testing.assert_array_equal(np.argmax(block, axis=0), np.arange(lmdp.n_interior))


def test_full_basis_original_exit_tasks_are_kept():
    lmdp = lazy_corridor(5, left_exit_reward=-1.0)
    basis, _ = solve_full_basis(lmdp, boundary_mass=0.1)
    P = _hand_built_augmented(lmdp, 0.1)
    n_aug = P.shape[0]
    copies = np.arange(lmdp.n_states, n_aug)
    boundary = np.concatenate([lmdp.boundary_states, copies])
    reward = np.full(n_aug, -0.1)
    reward[boundary] = -np.inf
    reward[0] = 0.0  # task 0: reach the original left exit only
    single = LMDP(sp.csr_array(P), reward, boundary)
    np.testing.assert_allclose(
        basis.desirability_basis[:, 0], dense_desirability(single), rtol=1e-12, atol=0
    )


@pytest.mark.parametrize("mass", [0.0, -0.1, np.nan, True])
def test_full_basis_bad_mass(mass):
    with pytest.raises((ValueError, TypeError), match="boundary_mass"):
        full_basis_lmdp(lazy_corridor(3), boundary_mass=mass)
    with pytest.raises((ValueError, TypeError), match="boundary_mass"):
        solve_full_basis(lazy_corridor(3), boundary_mass=mass)


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("Q", "match"),
    [
        pytest.param(
            np.eye(3), r"boundary_desirability_basis must have shape \(2, n_tasks\)", id="rows"
        ),
        pytest.param(np.ones(2), "boundary_desirability_basis must have shape", id="1-D"),
        pytest.param(np.ones((2, 0)), "boundary_desirability_basis must have shape", id="no-task"),
        pytest.param(-np.eye(2), "boundary_desirability_basis must be non-negative", id="negative"),
        pytest.param(
            np.full((2, 2), np.nan), "boundary_desirability_basis must be finite", id="NaN"
        ),
    ],
)
def test_solve_task_basis_bad_basis(Q, match):
    with pytest.raises(ValueError, match=match):
        solve_task_basis(lazy_corridor(3, left_exit_reward=-1.0), Q)


def test_solve_task_basis_needs_an_lmdp():
    with pytest.raises(TypeError, match="lmdp must be an LMDP"):
        solve_task_basis(np.eye(2))


@pytest.mark.parametrize(
    ("w", "match"),
    [
        ([1.0], r"task_weights must have shape \(2,\)"),
        ([1.0, 1.0, 1.0], "task_weights must have shape"),
        ([[1.0, 1.0]], "task_weights must have shape"),
        ([1.0, -0.1], "task_weights must be non-negative"),
        ([1.0, np.nan], "task_weights must be finite"),
        ([np.inf, 1.0], "task_weights must be finite"),
    ],
    ids=["short", "long", "2-D", "negative", "NaN", "inf"],
)
def test_compose_bad_weights(w, match):
    basis = solve_task_basis(lazy_corridor(3, left_exit_reward=-1.0))
    with pytest.raises(ValueError, match=match):
        compose(basis, w)


@pytest.mark.parametrize(
    ("log_w", "match"),
    [
        ([0.0], r"log_task_weights must have shape \(2,\)"),
        ([0.0, np.nan], "log_task_weights must not hold NaN"),
        ([0.0, np.inf], "log_task_weights must not hold NaN or"),
    ],
    ids=["short", "NaN", "+inf"],
)
def test_compose_log_bad_weights(log_w, match):
    basis = solve_task_basis(lazy_corridor(3, left_exit_reward=-1.0))
    with pytest.raises(ValueError, match=match):
        compose_log(basis, log_w)


@pytest.mark.parametrize(
    ("q", "match"),
    [
        ([1.0], r"boundary_desirability must have shape \(2,\)"),
        ([1.0, -1.0], "boundary_desirability must be non-negative"),
        ([1.0, np.nan], "boundary_desirability must be finite"),
    ],
    ids=["short", "negative", "NaN"],
)
def test_fit_task_weights_bad_target(q, match):
    basis = solve_task_basis(lazy_corridor(3, left_exit_reward=-1.0))
    with pytest.raises(ValueError, match=match):
        fit_task_weights(basis, q)


# --------------------------------------------------------------------------------------------
# Properties: composition in exponentiated space, not in raw rewards
# --------------------------------------------------------------------------------------------


@st.composite
def _two_tasks(draw):
    lmdp = draw(chain_lmdps(minus_inf_exits=False) | grid_lmdps(minus_inf_exits=False))
    n_b, lam = lmdp.n_boundary, lmdp.temperature
    r1 = np.array(draw(st.lists(st.floats(-1.0, 0.0), min_size=n_b, max_size=n_b)))
    r2 = np.array(draw(st.lists(st.floats(-1.0, 0.0), min_size=n_b, max_size=n_b)))
    j = draw(st.integers(0, n_b - 1))
    r2[j] = r1[j] - lam * draw(st.floats(1.0, 3.0))  # |r1 - r2| / lambda >= 1 somewhere
    a = draw(st.floats(0.25, 0.75))
    return lmdp, r1, r2, a


@PROPERTY
@given(_two_tasks())
def test_property_composition_in_exponentiated_space_only(case):
    lmdp, r1, r2, a = case
    b, lam = 1.0 - a, lmdp.temperature
    z1 = dense_desirability(lmdp, np.exp(r1 / lam))
    z2 = dense_desirability(lmdp, np.exp(r2 / lam))
    basis = solve_task_basis(lmdp, np.column_stack([np.exp(r1 / lam), np.exp(r2 / lam)]))
    composed = compose(basis, [a, b])
    r3 = lam * np.log(a * np.exp(r1 / lam) + b * np.exp(r2 / lam))
    z3 = solve_desirability(lmdp.with_boundary_reward(r3)).desirability
    np.testing.assert_allclose(composed, a * z1 + b * z2, rtol=1e-10, atol=0)
    np.testing.assert_allclose(z3, a * z1 + b * z2, rtol=1e-10, atol=0)
    z_raw = solve_desirability(lmdp.with_boundary_reward(a * r1 + b * r2)).desirability
    assert np.max(np.abs(z_raw - z3) / z3) > 1e-2
    assert np.all(z_raw <= z3 * (1 + 1e-10))


@PROPERTY
@given(chain_lmdps() | grid_lmdps(), st.integers(0, 2**32 - 1))
def test_property_random_weights_compose(lmdp, seed):
    rng = np.random.default_rng(seed)
    n_tasks = int(rng.integers(1, 5))
    Q = rng.uniform(0.0, 1.0, size=(lmdp.n_boundary, n_tasks))
    w = rng.uniform(0.0, 2.0, size=n_tasks)
    basis = solve_task_basis(lmdp, Q)
    np.testing.assert_allclose(
        compose(basis, w), dense_desirability(lmdp, Q @ w), rtol=1e-10, atol=1e-300
    )
