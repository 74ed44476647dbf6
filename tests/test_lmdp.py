"""The LMDP record: validation, derived blocks, immutability (row convention)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from lmdp_factories import dense_blocks, lazy_corridor, random_chain

from mlmdp_marl import LMDP, row_normalise


def _corridor_arrays(n_interior: int = 4):
    """Dense pieces of a valid lazy corridor: (P, reward, boundary)."""
    lmdp = lazy_corridor(n_interior)
    return lmdp.passive_dynamics.toarray(), np.array(lmdp.state_reward), [n_interior]


# --------------------------------------------------------------------------------------------
# Valid construction and derived quantities
# --------------------------------------------------------------------------------------------


def test_fields_partition_and_counts():
    rng = np.random.default_rng(0)
    lmdp = random_chain(12, rng, boundary_states=np.array([7, 2, 11]))
    assert lmdp.n_states == 12
    np.testing.assert_array_equal(lmdp.boundary_states, [2, 7, 11])  # sorted
    np.testing.assert_array_equal(lmdp.interior_states, [0, 1, 3, 4, 5, 6, 8, 9, 10])
    assert lmdp.n_boundary == 3 and lmdp.n_interior == 9
    assert lmdp.boundary_states.dtype == np.int64
    assert lmdp.state_reward.dtype == np.float64 and lmdp.state_reward.shape == (12,)
    assert isinstance(lmdp.passive_dynamics, sp.csr_array)
    assert lmdp.passive_dynamics.dtype == np.float64
    assert lmdp.temperature == 1.0 and isinstance(lmdp.temperature, float)


@pytest.mark.parametrize(
    "convert",
    [
        lambda P: P,
        lambda P: P.tolist(),
        lambda P: sp.csr_matrix(P),
        lambda P: sp.coo_array(P),
        lambda P: sp.csc_array(P),
        lambda P: sp.lil_matrix(P),
    ],
    ids=["ndarray", "list", "csr_matrix", "coo_array", "csc_array", "lil_matrix"],
)
def test_accepts_dense_and_sparse_inputs(convert):
    P, reward, boundary = _corridor_arrays()
    lmdp = LMDP(convert(P), reward, boundary)
    np.testing.assert_array_equal(lmdp.passive_dynamics.toarray(), P)
    assert isinstance(lmdp.passive_dynamics, sp.csr_array)


def test_duplicate_coo_entries_are_summed_and_explicit_zeros_dropped():
    # row 0: 0.25 + 0.25 into state 1 (duplicates), 0.5 into the exit, and an explicit zero to 0
    rows = [0, 0, 0, 0, 1]
    cols = [1, 1, 2, 0, 2]
    vals = [0.25, 0.25, 0.5, 0.0, 1.0]
    P = sp.coo_array((vals, (rows, cols)), shape=(3, 3))
    lmdp = LMDP(P, [-1.0, -1.0, 0.0], [2])
    csr = lmdp.passive_dynamics
    np.testing.assert_array_equal(csr.toarray()[0], [0.0, 0.5, 0.5])
    assert csr.nnz == 3  # (0,1), (0,2), (1,2): no explicit zero kept
    assert np.all(np.diff(csr.indices[csr.indptr[0] : csr.indptr[1]]) > 0)  # sorted indices


def test_blocks_match_dense_slices():
    rng = np.random.default_rng(1)
    lmdp = random_chain(15, rng, n_boundary=4, long_range_edges=6, temperature=0.7)
    interior, boundary, P_II, P_IB = dense_blocks(lmdp)
    np.testing.assert_array_equal(lmdp.interior_interior.toarray(), P_II)
    np.testing.assert_array_equal(lmdp.interior_boundary.toarray(), P_IB)
    reward = np.asarray(lmdp.state_reward)
    np.testing.assert_allclose(
        lmdp.exponentiated_interior_reward, np.exp(reward[interior] / 0.7), rtol=1e-15
    )
    np.testing.assert_allclose(lmdp.boundary_desirability, np.exp(reward[boundary] / 0.7))
    # interior rows of the stacked blocks sum to one (row convention)
    sums = P_II.sum(axis=1) + P_IB.sum(axis=1)
    np.testing.assert_allclose(sums, 1.0, atol=1e-12)


def test_minus_infinity_exit_reward_gives_zero_boundary_desirability():
    P, reward, _ = _corridor_arrays(3)
    # make state 0 a second exit
    P[0] = 0.0
    P[1] = [1 / 3, 1 / 3, 1 / 3, 0.0]
    reward[0] = -np.inf
    lmdp = LMDP(P, reward, [0, 3])
    np.testing.assert_array_equal(lmdp.boundary_desirability, [0.0, 1.0])


def test_boundary_rows_are_ignored():
    """Boundary rows may be empty or hold any non-negative numbers: only interior rows count."""
    P, reward, boundary = _corridor_arrays(3)
    P[3] = 0.0  # empty boundary row
    LMDP(P, reward, boundary)
    P[3] = [0.7, 0.7, 0.7, 0.7]  # sums to 2.8
    LMDP(P, reward, boundary)


def test_row_sum_tolerance():
    P, reward, boundary = _corridor_arrays(3)
    P[1, 1] += 1e-12
    LMDP(P, reward, boundary)  # within 1e-9
    P[1, 1] += 1e-6
    with pytest.raises(ValueError, match=r"passive_dynamics.*row 1 sums to"):
        LMDP(P, reward, boundary)


def test_multi_hop_reachability_is_accepted_and_direction_matters():
    # 0 -> 1 -> 2 -> exit 3: state 0 reaches the exit only through 1 and 2
    P = np.zeros((4, 4))
    P[0, 1] = 1.0
    P[1, 2] = 1.0
    P[2, 3] = 1.0
    LMDP(P, [-1.0, -1.0, -1.0, 0.0], [3])
    # a trap: 0 can step to the exit, but state 1 (reachable from 0) only loops on itself
    P = np.zeros((3, 3))
    P[0, 1] = 0.5
    P[0, 2] = 0.5
    P[1, 1] = 1.0
    with pytest.raises(ValueError, match=r"passive_dynamics.*state 1.*singular"):
        LMDP(P, [-1.0, -1.0, 0.0], [2])


def test_with_boundary_reward_builds_a_new_record():
    P, reward, _ = _corridor_arrays(3)
    P[0] = 0.0
    P[1] = [1 / 3, 1 / 3, 1 / 3, 0.0]
    lmdp = LMDP(P, reward, [0, 3])
    other = lmdp.with_boundary_reward([-2.0, -np.inf])
    assert other is not lmdp
    np.testing.assert_array_equal(other.state_reward[[0, 3]], [-2.0, -np.inf])
    np.testing.assert_array_equal(other.state_reward[[1, 2]], lmdp.state_reward[[1, 2]])
    np.testing.assert_array_equal(lmdp.state_reward[[0, 3]], reward[[0, 3]])  # unchanged
    assert other.passive_dynamics.toarray().tolist() == lmdp.passive_dynamics.toarray().tolist()
    with pytest.raises(ValueError, match="boundary_reward"):
        lmdp.with_boundary_reward([0.0])


def test_repr_is_self_describing():
    lmdp = lazy_corridor(5, temperature=0.5)
    assert repr(lmdp) == "LMDP(n_states=6, n_interior=5, n_boundary=1, temperature=0.5)"


# --------------------------------------------------------------------------------------------
# Immutability
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name",
    ["passive_dynamics", "state_reward", "boundary_states", "temperature", "interior_states"],
)
def test_record_is_frozen(name):
    lmdp = lazy_corridor(4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(lmdp, name, None)


@pytest.mark.parametrize(
    "get",
    [
        lambda m: m.state_reward,
        lambda m: m.boundary_states,
        lambda m: m.interior_states,
        lambda m: m.passive_dynamics.data,
        lambda m: m.passive_dynamics.indices,
        lambda m: m.passive_dynamics.indptr,
        lambda m: m.interior_interior.data,
        lambda m: m.interior_boundary.data,
        lambda m: m.exponentiated_interior_reward,
        lambda m: m.boundary_desirability,
    ],
    ids=[
        "state_reward",
        "boundary_states",
        "interior_states",
        "P.data",
        "P.indices",
        "P.indptr",
        "R_II.data",
        "R_IB.data",
        "exp_reward",
        "q_b",
    ],
)
def test_arrays_are_read_only(get):
    lmdp = lazy_corridor(4)
    array = get(lmdp)
    assert not array.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        array[0] = array[0]


def test_sparse_item_assignment_cannot_mutate_the_record():
    lmdp = lazy_corridor(4)
    before = lmdp.passive_dynamics.toarray()
    with pytest.raises(ValueError):
        lmdp.passive_dynamics[0, 0] = 0.5  # existing entry
    with pytest.warns(sp.SparseEfficiencyWarning), pytest.raises(ValueError):
        lmdp.passive_dynamics[0, 3] = 0.5  # new entry (structure change)
    np.testing.assert_array_equal(lmdp.passive_dynamics.toarray(), before)


def test_caller_arrays_are_copied_not_frozen():
    P, reward, _ = _corridor_arrays(4)
    boundary = np.array([4])
    P_sparse = sp.csr_array(P)
    lmdp = LMDP(P_sparse, reward, boundary)
    assert reward.flags.writeable and boundary.flags.writeable and P_sparse.data.flags.writeable
    reward[0] = 99.0
    boundary[0] = 0
    P_sparse.data[0] = 0.0
    assert lmdp.state_reward[0] == -0.1
    assert lmdp.boundary_states[0] == 4
    assert lmdp.passive_dynamics[0, 0] == pytest.approx(2 / 3)


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


def _bad_dynamics_cases():
    P, _, _ = _corridor_arrays(4)
    nan = P.copy()
    nan[0, 0] = np.nan
    inf = P.copy()
    inf[0, 0] = np.inf
    negative = P.copy()
    negative[1, 0] += 0.5
    negative[1, 1] -= 0.5  # row still sums to one, one entry is -1/6
    short = P.copy()
    short[2, 2] = 0.0  # row 2 sums to 2/3
    return [
        pytest.param("abc", TypeError, "passive_dynamics", id="string"),
        pytest.param(None, TypeError, "passive_dynamics", id="None"),
        pytest.param(np.zeros((2, 5, 5)), ValueError, "passive_dynamics must be 2-D", id="3-D"),
        pytest.param(np.ones(5) / 5, ValueError, "passive_dynamics must be 2-D", id="1-D"),
        pytest.param(np.array([["a"] * 5] * 5), TypeError, "passive_dynamics", id="str-dtype"),
        pytest.param(P[:4], ValueError, "passive_dynamics must be square", id="non-square"),
        pytest.param(nan, ValueError, "passive_dynamics entries must be finite", id="NaN"),
        pytest.param(inf, ValueError, "passive_dynamics entries must be finite", id="inf"),
        pytest.param(negative, ValueError, "passive_dynamics.*non-negative", id="negative"),
        pytest.param(short, ValueError, "passive_dynamics.*sum to 1.*row 2", id="row-sum"),
        pytest.param(
            sp.csr_array(short), ValueError, "passive_dynamics.*sum to 1", id="row-sum-sparse"
        ),
    ]


@pytest.mark.parametrize(("dynamics", "error", "match"), _bad_dynamics_cases())
def test_bad_passive_dynamics(dynamics, error, match):
    _, reward, boundary = _corridor_arrays(4)
    with pytest.raises(error, match=match):
        LMDP(dynamics, reward, boundary)


def test_empty_dynamics():
    with pytest.raises(ValueError, match="passive_dynamics"):
        LMDP(np.zeros((0, 0)), np.zeros(0), [0])


def test_closed_interior_loop_is_singular():
    # 0 <-> 1 is a closed loop; 2 -> exit 3
    P = np.zeros((4, 4))
    P[0, 1] = P[1, 0] = 1.0
    P[2, 3] = 1.0
    with pytest.raises(ValueError, match=r"passive_dynamics.*2 cannot.*singular"):
        LMDP(P, [-1.0, -1.0, -1.0, 0.0], [3])


@pytest.mark.parametrize(
    ("boundary", "error", "match"),
    [
        pytest.param([], ValueError, "boundary_states must not be empty", id="empty"),
        pytest.param([5], ValueError, r"boundary_states must lie in \[0, 5\)", id="too-large"),
        pytest.param([-1], ValueError, "boundary_states must lie in", id="negative"),
        pytest.param([4, 4], ValueError, "boundary_states must not repeat", id="repeated"),
        pytest.param([4.0], TypeError, "boundary_states", id="float"),
        pytest.param(
            np.array([0, 0, 0, 0, 1], dtype=bool), TypeError, "boundary_states", id="mask"
        ),
        pytest.param("4", TypeError, "boundary_states", id="string"),
    ],
)
def test_bad_boundary_states(boundary, error, match):
    P, reward, _ = _corridor_arrays(4)
    with pytest.raises(error, match=match):
        LMDP(P, reward, boundary)


@pytest.mark.parametrize(
    ("temperature", "error"),
    [
        (0.0, ValueError),
        (-1.0, ValueError),
        (np.nan, ValueError),
        (np.inf, ValueError),
        (True, TypeError),
        ("1.0", TypeError),
        (None, TypeError),
    ],
    ids=["zero", "negative", "NaN", "inf", "bool", "string", "None"],
)
def test_bad_temperature(temperature, error):
    P, reward, boundary = _corridor_arrays(4)
    with pytest.raises(error, match="temperature"):
        LMDP(P, reward, boundary, temperature)


def test_numpy_scalar_temperature_is_accepted():
    P, reward, boundary = _corridor_arrays(4)
    assert LMDP(P, reward, boundary, np.float32(0.5)).temperature == 0.5


def _with(reward, index, value):
    reward = np.array(reward)
    reward[index] = value
    return reward


@pytest.mark.parametrize(
    ("make_reward", "match"),
    [
        pytest.param(lambda r: r[:4], r"state_reward must have shape \(5,\)", id="short"),
        pytest.param(lambda r: np.append(r, 0.0), "state_reward must have shape", id="long"),
        pytest.param(lambda r: -0.1, "state_reward must have shape", id="scalar"),
        pytest.param(lambda r: _with(r, 0, np.nan), "state_reward.*interior", id="NaN-interior"),
        pytest.param(lambda r: _with(r, 1, np.inf), "state_reward.*interior", id="inf-interior"),
        pytest.param(lambda r: _with(r, 2, -np.inf), "state_reward.*interior", id="-inf-interior"),
        pytest.param(lambda r: _with(r, 4, np.nan), "state_reward at boundary", id="NaN-boundary"),
        pytest.param(lambda r: _with(r, 4, np.inf), "state_reward at boundary", id="inf-boundary"),
    ],
)
def test_bad_state_reward(make_reward, match):
    P, reward, boundary = _corridor_arrays(4)
    with pytest.raises(ValueError, match=match):
        LMDP(P, make_reward(reward), boundary)


@pytest.mark.parametrize("shape", [(5, 1), (1, 5)], ids=["column", "row"])
def test_two_dimensional_state_reward_is_rejected(shape):
    P, reward, boundary = _corridor_arrays(4)
    with pytest.raises(ValueError, match="state_reward must have shape"):
        LMDP(P, reward.reshape(shape), boundary)


def test_non_numeric_state_reward_names_the_argument():
    P, _, boundary = _corridor_arrays(4)
    with pytest.raises((TypeError, ValueError), match="state_reward"):
        LMDP(P, ["a", "b", "c", "d", "e"], boundary)


# --------------------------------------------------------------------------------------------
# row_normalise
# --------------------------------------------------------------------------------------------


def test_row_normalise_by_hand():
    M = sp.csr_array(np.array([[1.0, 3.0, 0.0], [0.0, 0.0, 0.0], [0.0, 2.0, 2.0]]))
    out = row_normalise(M)
    assert isinstance(out, sp.csr_array)
    np.testing.assert_allclose(
        out.toarray(), [[0.25, 0.75, 0.0], [0.0, 0.0, 0.0], [0.0, 0.5, 0.5]], rtol=1e-15
    )
    np.testing.assert_array_equal(M.toarray()[0], [1.0, 3.0, 0.0])  # input untouched


def test_row_normalise_rectangular():
    rng = np.random.default_rng(3)
    M = sp.random_array((7, 11), density=0.4, random_state=rng, format="csr")
    out = row_normalise(M).toarray()
    sums = M.toarray().sum(axis=1)
    np.testing.assert_allclose(out.sum(axis=1)[sums > 0], 1.0, atol=1e-15)
    np.testing.assert_array_equal(out[sums == 0], 0.0)
    assert out.shape == (7, 11)
