"""Detailed balance of the passive dynamics and the symmetric (LDL^T) window solves of the sweep.

References: hand-computed weights; detailed balance itself; SuperLU's LU of the same system; the
sweep with the symmetric path switched off (every window by LU).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from hypothesis import given, settings
from hypothesis import strategies as st
from lmdp_factories import grid_lmdp, random_chain

import mlmdp_marl.solve as solve_module
from mlmdp_marl import LMDP
from mlmdp_marl.detailed_balance import SymmetricFactor, detailed_balance_log_weights
from mlmdp_marl.solve import _log_sweep


def _lmdp(P, boundary, reward=-0.5) -> LMDP:
    P = sp.csr_array(np.asarray(P, dtype=float))
    n = P.shape[0]
    return LMDP(P, np.full(n, reward), np.asarray(boundary), 1.0)


def _balanced(lmdp: LMDP, log_pi: np.ndarray) -> float:
    """Largest |pi_i p(j|i) - pi_j p(i|j)| / (pi_i p(j|i)) over steps between interior states."""
    P = lmdp.passive_dynamics.toarray()
    interior = lmdp.interior_states
    worst = 0.0
    for i in interior:
        for j in interior:
            if i != j and P[i, j] > 0:
                forward = np.exp(log_pi[i]) * P[i, j]
                worst = max(worst, abs(forward - np.exp(log_pi[j]) * P[j, i]) / forward)
    return worst


def test_hand_computed_weights_of_a_lazy_path():
    # 0 <-> 1 <-> 2 -> exit 3; p(.|0) = 1/2 stay, 1/2 right; p(.|1) = 1/3 each; p(.|2) = 1/3 each
    P = [
        [1 / 2, 1 / 2, 0, 0],
        [1 / 3, 1 / 3, 1 / 3, 0],
        [0, 1 / 3, 1 / 3, 1 / 3],
        [0, 0, 0, 1],
    ]
    log_pi = detailed_balance_log_weights(_lmdp(P, [3]))
    # pi_0 = 1 (the component's first state); pi_1 = pi_0 (1/2) / (1/3); pi_2 = pi_1 (1/3) / (1/3)
    np.testing.assert_allclose(np.exp(log_pi[:3]), [1.0, 1.5, 1.5], rtol=1e-15)
    assert log_pi[3] == 0.0  # boundary: unused


def test_a_biased_cycle_is_not_reversible():
    # three states in a ring, clockwise 0.5 and anticlockwise 0.3: Kolmogorov's criterion fails
    P = np.zeros((4, 4))
    for i in range(3):
        P[i, (i + 1) % 3], P[i, (i - 1) % 3], P[i, 3] = 0.5, 0.3, 0.2
    P[3, 3] = 1.0
    assert detailed_balance_log_weights(_lmdp(P, [3])) is None


def test_a_one_way_step_is_not_reversible():
    P = [[0.5, 0.5, 0, 0], [0, 0.5, 0.25, 0.25], [0, 0.5, 0.25, 0.25], [0, 0, 0, 1]]
    assert detailed_balance_log_weights(_lmdp(P, [3])) is None  # 0 -> 1 but never 1 -> 0


def test_steps_into_the_boundary_do_not_count():
    # a one-way step into a boundary state is fine: the boundary is not in the system
    P = [[0.5, 0.25, 0.25, 0], [0.5, 0.5, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    log_pi = detailed_balance_log_weights(_lmdp(P, [2, 3]))
    np.testing.assert_allclose(np.exp(log_pi[:2]), [1.0, 0.5], rtol=1e-15)


def test_each_component_is_pinned_at_its_first_state():
    # {0, 1} and {2, 3} do not communicate; each reaches the exit 4
    P = [
        [0.4, 0.4, 0, 0, 0.2],
        [0.2, 0.6, 0, 0, 0.2],
        [0, 0, 0.5, 0.25, 0.25],
        [0, 0, 0.5, 0.5, 0],
        [0, 0, 0, 0, 1],
    ]
    log_pi = detailed_balance_log_weights(_lmdp(P, [4]))
    np.testing.assert_allclose(np.exp(log_pi[:4]), [1.0, 2.0, 1.0, 0.5], rtol=1e-15)


@settings(max_examples=40, deadline=None)
@given(st.integers(3, 60), st.integers(0, 2**31 - 1))
def test_any_birth_death_chain_is_reversible(n_states, seed):
    lmdp = random_chain(n_states, np.random.default_rng(seed))
    log_pi = detailed_balance_log_weights(lmdp)
    assert log_pi is not None
    assert _balanced(lmdp, log_pi) < 1e-13


@settings(max_examples=30, deadline=None)
@given(st.integers(6, 40), st.integers(0, 2**31 - 1))
def test_chains_with_random_jumps_are_reversible_only_if_balanced(n_states, seed):
    lmdp = random_chain(n_states, np.random.default_rng(seed), long_range_edges=3)
    log_pi = detailed_balance_log_weights(lmdp)
    if log_pi is not None:  # rare (a jump and its reverse in balance): then it must hold
        assert _balanced(lmdp, log_pi) < 1e-11


def test_a_symmetric_grid_walk_has_constant_weights():
    lmdp = grid_lmdp(7, 5, [0], reward=-1.0)  # every move 0.2, walls reflect: P = P^T
    log_pi = detailed_balance_log_weights(lmdp)
    assert log_pi is not None
    np.testing.assert_allclose(log_pi[lmdp.interior_states], 0.0, atol=1e-15)


def test_uniform_moves_over_a_room_mask_give_pi_the_number_of_moves():
    # 3 x 3 room with its centre blocked; p(.|i) uniform over stay + free neighbours; exit at 0
    free = [(r, c) for r in range(3) for c in range(3) if (r, c) != (1, 1)]
    index = {cell: k for k, cell in enumerate(free)}
    n = len(free) + 1
    P = np.zeros((n, n))
    for (r, c), k in index.items():
        targets = [k] + [
            index[(r + dr, c + dc)]
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if (r + dr, c + dc) in index
        ]
        if k == 0:
            targets.append(n - 1)
        P[k, targets] = 1.0 / len(targets)
    P[n - 1, n - 1] = 1.0
    lmdp = _lmdp(P, [n - 1])
    log_pi = detailed_balance_log_weights(lmdp)
    moves = (P[:-1] > 0).sum(axis=1)
    np.testing.assert_allclose(np.exp(log_pi[:-1]), moves / moves[0], rtol=1e-14)
    assert _balanced(lmdp, log_pi) < 1e-14


def _window(seed: int, size: int = 300):
    """A reversible window system: a random birth-death chain, its first and last state exits."""
    lmdp = random_chain(
        size + 2, np.random.default_rng(seed), boundary_states=np.array([0, size + 1])
    )
    P = sp.csr_array(lmdp.passive_dynamics)
    window = lmdp.interior_states
    block = sp.csr_array(P[window][:, window]).tocoo()
    log_m = np.asarray(lmdp.state_reward)[window] / lmdp.temperature
    return lmdp, window, block, log_m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_symmetric_factor_solves_like_superlu(seed):
    lmdp, window, block, log_m = _window(seed)
    log_pi = detailed_balance_log_weights(lmdp)[window]
    factor = SymmetricFactor.build(block.row, block.col, block.data, log_pi, log_m)
    assert factor is not None
    m = np.exp(log_m)
    system = sp.csc_array(sp.eye(window.size) - sp.diags(m) @ block)
    rhs = np.random.default_rng(seed).random((window.size, 3))
    expected = spla.splu(system).solve(rhs)
    np.testing.assert_allclose(factor.solve(rhs), expected, rtol=1e-12, atol=0)


def test_symmetric_factor_declines_a_scaling_beyond_float_range():
    lmdp, window, block, log_m = _window(0)
    log_pi = detailed_balance_log_weights(lmdp)[window]
    log_m = log_m.copy()
    log_m[0] = -650.0  # pi / m would span more than exp(600)
    assert SymmetricFactor.build(block.row, block.col, block.data, log_pi, log_m) is None


@pytest.fixture(scope="module")
def underflowing_grid() -> LMDP:
    return grid_lmdp(90, 90, [0], reward=-4.0)  # z spans about 1e-450 ... 1e-600


def _sweep(lmdp: LMDP, **options) -> np.ndarray:
    log_boundary = np.asarray(lmdp.state_reward)[lmdp.boundary_states] / lmdp.temperature
    return _log_sweep(lmdp, log_boundary, **options)


def test_sweep_with_ldlt_windows_equals_the_lu_sweep(underflowing_grid, monkeypatch):
    built = []
    original = SymmetricFactor.build

    def counting(*args):
        factor = original(*args)
        built.append(factor is not None)
        return factor

    monkeypatch.setattr(solve_module.SymmetricFactor, "build", staticmethod(counting))
    symmetric = _sweep(underflowing_grid, split_above=1000)
    assert built and all(built)  # every window of the reversible grid went through LDL^T
    monkeypatch.setattr(solve_module, "detailed_balance_log_weights", lambda lmdp: None)
    by_lu = _sweep(underflowing_grid, split_above=1000)
    assert np.all(np.isfinite(symmetric)) and symmetric.min() < -745
    np.testing.assert_allclose(symmetric, by_lu, rtol=1e-13, atol=0)


def test_sweep_uses_lu_for_non_reversible_dynamics(monkeypatch):
    lmdp = random_chain(400, np.random.default_rng(3), long_range_edges=40, reward_range=(-9, -5))
    assert detailed_balance_log_weights(lmdp) is None

    def fail(*args):
        raise AssertionError("LDL^T used on non-reversible dynamics")

    monkeypatch.setattr(solve_module.SymmetricFactor, "build", staticmethod(fail))
    log_z = _sweep(lmdp)
    assert np.all(np.isfinite(log_z[lmdp.interior_states]))


def _lu_sweep(lmdp: LMDP, monkeypatch) -> np.ndarray:
    with monkeypatch.context() as patch:
        patch.setattr(solve_module, "detailed_balance_log_weights", lambda lmdp: None)
        return _sweep(lmdp)


def test_windows_with_very_uneven_rewards_stay_exact(monkeypatch):
    # review case: a wall of -595 cells near a second exit at log z -560 made C = pi / m span
    # exp(595); scaled right-hand sides underflowed and log z was off by 53 nats
    height = width = 40
    reward = np.full(height * width, -8.0)
    reward[[(height - 3) * width + c for c in range(width - 12, width - 2)]] = -595.0
    lmdp = grid_lmdp(
        height,
        width,
        np.array([0, height * width - 1]),
        reward=reward,
        boundary_reward=np.array([0.0, -560.0]),
    )
    np.testing.assert_allclose(_sweep(lmdp), _lu_sweep(lmdp, monkeypatch), rtol=1e-12, atol=0)


def test_sticky_states_keep_their_diagonal_exact(monkeypatch):
    # review case: p(i|i) = 1 - 1e-8; the diagonal formed as pi/m - pi p(i|i) lost 7 digits
    n, stay, bias = 600, 1 - 1e-8, 0.7
    inner = np.arange(1, n - 1)
    P = sp.csr_array(
        (
            np.r_[
                np.full(n - 2, (1 - stay) * bias), np.full(n - 2, (1 - stay) * (1 - bias))
            ].tolist()
            + [stay] * (n - 2)
            + [1.0, 1.0],
            (np.r_[inner, inner, inner, 0, n - 1], np.r_[inner + 1, inner - 1, inner, 0, n - 1]),
        ),
        shape=(n, n),
    )
    reward = np.r_[-1300.0, np.zeros(n - 2), -300.0]
    lmdp = LMDP(P, reward, np.array([0, n - 1]), 1.0)
    assert detailed_balance_log_weights(lmdp) is not None
    np.testing.assert_allclose(_sweep(lmdp), _lu_sweep(lmdp, monkeypatch), rtol=1e-11, atol=0)
