"""The log sweep's split windows: two overlapping parts, solved in worker threads.

Splitting is forced on small problems with ``split_above``; the references are the unsplit,
unwindowed sweep (one window: every unknown state) and the log Bellman residual.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from lmdp_factories import grid_lmdp, random_chain, random_grid

from mlmdp_marl import LMDP, solve_desirability
from mlmdp_marl.solve import _log_sweep


def _sweep(lmdp: LMDP, **options) -> np.ndarray:
    log_boundary = np.asarray(lmdp.state_reward)[lmdp.boundary_states] / lmdp.temperature
    return _log_sweep(lmdp, log_boundary, **options)


def _log_bellman_residual(lmdp: LMDP, log_z: np.ndarray) -> float:
    rows = sp.csr_array(lmdp.passive_dynamics[lmdp.interior_states])
    logits = np.log(rows.data) + log_z[rows.indices]
    starts = rows.indptr[:-1]
    peak = np.maximum.reduceat(logits, starts)
    total = np.add.reduceat(np.exp(logits - np.repeat(peak, np.diff(rows.indptr))), starts)
    reward = np.asarray(lmdp.state_reward)[lmdp.interior_states] / lmdp.temperature
    return float(np.max(np.abs(log_z[lmdp.interior_states] - reward - peak - np.log(total))))


def _reference(lmdp: LMDP) -> np.ndarray:
    return _sweep(lmdp, initial_radius=lmdp.n_states, split_above=None)


@pytest.fixture(scope="module")
def underflowing_grid() -> LMDP:
    return grid_lmdp(120, 120, [0], reward=-4.0)  # z spans about 1e-600


def test_split_windows_are_exact_and_bit_identical_for_1_and_2_threads(underflowing_grid):
    lmdp = underflowing_grid
    record: list = []
    one = _sweep(lmdp, split_above=1000, threads=1, record=record)
    two = _sweep(lmdp, split_above=1000, threads=2)
    assert np.array_equal(one, two)  # bit for bit
    split = [r for r in record if r["parts"] == 2 and not r["redone"]]
    assert len(split) >= 2 and all(r["solved"] > r["window"] for r in split)  # parts overlap
    assert np.all(np.isfinite(one)) and one.min() < -745
    np.testing.assert_allclose(one, _reference(lmdp), rtol=1e-12, atol=0)
    assert _log_bellman_residual(lmdp, one) < 1e-11


def test_unsplit_and_split_sweeps_agree(underflowing_grid):
    lmdp = underflowing_grid
    unsplit = _sweep(lmdp, split_above=None)
    split = _sweep(lmdp, split_above=1500, overlap=0.1)  # thin overlap: more states miss the cut
    np.testing.assert_allclose(split, unsplit, rtol=1e-12, atol=0)


def _grid_with_jumps(side: int, n_jumps: int, seed: int) -> LMDP:
    """``grid_lmdp(side, side, [0])``, reward -1, plus ``n_jumps`` long-range steps (weight 0.2)."""
    base = grid_lmdp(side, side, [0], reward=-1.0)
    rng = np.random.default_rng(seed)
    n = base.n_states
    sources = rng.choice(np.arange(1, n), size=n_jumps, replace=False)
    jumps = sp.csr_array((np.full(n_jumps, 0.2), (sources, rng.integers(0, n, n_jumps))), (n, n))
    P = sp.csr_array(base.passive_dynamics + jumps)
    P = sp.csr_array(sp.diags_array(1.0 / P.sum(axis=1)) @ P)
    return LMDP(P, base.state_reward, base.boundary_states, base.temperature)


@pytest.mark.parametrize("seed", [0, 1])
def test_split_windows_on_a_grid_with_long_range_jumps(seed):
    lmdp = _grid_with_jumps(90, 25, seed)
    record: list = []
    log_z = _sweep(lmdp, split_above=800, threads=2, record=record)
    assert any(r["parts"] == 2 for r in record)
    assert np.all(np.isfinite(log_z))
    np.testing.assert_allclose(log_z, _reference(lmdp), rtol=0, atol=1e-11)
    assert _log_bellman_residual(lmdp, log_z) < 1e-11
    assert np.array_equal(log_z, _sweep(lmdp, split_above=800, threads=1))


def test_split_sweep_on_a_chain_with_long_range_jumps():
    rng = np.random.default_rng(0)
    lmdp = random_chain(3000, rng, n_boundary=2, long_range_edges=30, reward_range=(-6.0, -2.0))
    log_z = _sweep(lmdp, initial_radius=2, split_above=200, threads=2)
    np.testing.assert_allclose(log_z, _reference(lmdp), rtol=0, atol=1e-11)
    assert _log_bellman_residual(lmdp, log_z) < 1e-11


def test_split_windows_on_a_random_grid_with_several_exits():
    rng = np.random.default_rng(3)
    lmdp = random_grid(60, 70, rng, n_boundary=3, reward_range=(-4.0, -0.5))
    record: list = []
    log_z = _sweep(lmdp, split_above=500, record=record)
    assert any(r["parts"] == 2 for r in record)
    np.testing.assert_allclose(log_z, _reference(lmdp), rtol=0, atol=1e-11)
    assert _log_bellman_residual(lmdp, log_z) < 1e-11


def test_positive_rewards_are_never_split():
    lmdp = grid_lmdp(40, 40, [0], reward=np.where(np.arange(1600) % 7 == 0, 0.05, -1.0))
    record: list = []
    log_z = _sweep(lmdp, split_above=10, record=record)
    assert all(r["parts"] == 1 for r in record)  # no a-priori bound z <= exp(scale) there
    np.testing.assert_allclose(log_z, _reference(lmdp), rtol=0, atol=1e-11)


def test_threads_argument_of_solve_desirability(underflowing_grid):
    lmdp = underflowing_grid
    one = solve_desirability(lmdp, log_space=True, threads=1)
    two = solve_desirability(lmdp, log_space=True, threads=2)
    assert one.method == two.method == "sweep"
    assert np.array_equal(one.log_desirability, two.log_desirability)
    with pytest.raises(ValueError, match="threads"):
        solve_desirability(lmdp, log_space=True, threads=0)
