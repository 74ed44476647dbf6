"""The forager kernels against hand computations and numpy references, and batch independence.

Each kernel of :mod:`mlmdp_marl.forager_kernels` is the one implementation of its rule; here it
is checked against a direct numpy transcription of the equation (or a hand-computed case), and
a batch of K rows is checked to give, row by row, exactly what each row gives alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mlmdp_marl.forager_kernels import (
    LOW_DESIRABILITY,
    base_tasks,
    behaviour_index,
    composed_log_factor,
    controlled_row,
    copy_weight,
    copy_weights,
    count_units,
    draw_index,
    layer_desirabilities,
    near_max,
    next_state_index,
    novelty_log_weights,
    range_scaled,
    target_desirability,
    task_weights,
)

counts_strategy = arrays(
    np.float64,
    st.tuples(st.integers(1, 4), st.integers(1, 12)),
    elements=st.floats(0, 1e4, allow_nan=False).map(float).map(round),
)
positive = st.floats(1e-6, 1.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(counts=counts_strategy, sharpness=st.floats(0, 50))
def test_novelty_is_minus_beta_counts_above_their_minimum(counts, sharpness) -> None:
    got = novelty_log_weights(counts, sharpness)
    want = -sharpness * (counts - counts.min(axis=1, keepdims=True))
    np.testing.assert_array_equal(got, want)
    assert np.all(got <= 0) and np.all(got.max(axis=1) == 0)


@settings(max_examples=60, deadline=None)
@given(counts=counts_strategy, factor=st.floats(0.01, 100))
def test_count_units_are_the_mean_count_at_least_one_and_scale_free(counts, factor) -> None:
    units = count_units(counts)
    np.testing.assert_allclose(units, np.maximum(counts.mean(axis=1), 1.0), rtol=1e-12)
    # relative counts do not grow with the counts: f / unit of c f is f / unit of f
    # wherever both means are >= 1
    scaled = counts * factor
    both = (counts.mean(axis=1) >= 1) & (scaled.mean(axis=1) >= 1)
    np.testing.assert_allclose(
        (scaled / count_units(scaled)[:, None])[both],
        (counts / units[:, None])[both],
        rtol=1e-12,
    )


@settings(max_examples=60, deadline=None)
@given(counts=counts_strategy, sharpness=st.floats(0, 10), data=st.data())
def test_copy_weights_apply_the_scalar_rule_entry_by_entry(counts, sharpness, data) -> None:
    offsets = data.draw(arrays(np.float64, counts.shape, elements=st.floats(-50, 50)))
    got = copy_weights(offsets, counts, sharpness)
    for index in np.ndindex(counts.shape):
        assert got[index] == copy_weight(offsets[index], counts[index], sharpness)
    np.testing.assert_allclose(got, np.exp(offsets - sharpness * counts), rtol=1e-14)


def test_copy_weight_by_hand() -> None:
    assert copy_weight(2.0, 3.0, 0.5) == pytest.approx(math.exp(0.5))
    assert copy_weight(-math.inf, 3.0, 0.5) == 0.0  # a flushed copy stays flushed


def _membership(rng, n, m):
    D = rng.random((n, m)) * (rng.random((n, m)) < 0.7)
    sums = D.sum(axis=1, keepdims=True)
    return np.divide(D, sums, out=np.zeros_like(D), where=sums > 0)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("kappa", [0.0, 0.5, 20.0])
def test_composed_log_factor_is_kappa_log_drive_over_peak(seed, kappa) -> None:
    rng = np.random.default_rng(seed)
    n, m, k = 9, 4, 3
    membership = _membership(rng, n, m)
    upper = rng.random((k, m)) * np.array([[1.0], [0.0], [1e-200]])  # a row with no drive
    got = composed_log_factor(membership, upper, kappa)
    for row in range(k):
        drive = membership @ upper[row]
        if not drive.max() > 0:
            np.testing.assert_array_equal(got[row], 0.0)
            continue
        with np.errstate(divide="ignore"):
            want = kappa * np.maximum(np.log(drive / drive.max()), -1e5 / max(kappa, 1.0))
        np.testing.assert_allclose(got[row], want, rtol=1e-12, atol=1e-12)
    assert np.all(got <= 0)


def test_layer_desirabilities_are_z_equals_Zw_plus_scaled_frontier() -> None:
    rng = np.random.default_rng(3)
    basis, frontier = rng.random((6, 6)), rng.random(6)
    log_w = np.log(rng.random((2, 6)))
    log_w[1, 2] = -np.inf
    scales = np.array([1.0, 3.5])
    got = layer_desirabilities(basis, frontier, log_w, scales)
    want = np.exp(log_w) @ basis.T + scales[:, None] * frontier
    np.testing.assert_allclose(got, want, rtol=1e-13)


@pytest.mark.parametrize("seed", range(4))
def test_a_batch_is_its_rows_alone_bit_for_bit(seed) -> None:
    rng = np.random.default_rng(seed)
    k, n, m = 5, 11, 4
    counts = rng.integers(0, 40, size=(k, n)).astype(float)
    membership = _membership(rng, n, m)
    upper = rng.random((k, m))
    basis, frontier = rng.random((n, n)), rng.random(n)
    log_w = np.log(rng.random((k, n)))
    scales = rng.random(k) + 0.5
    batch = [
        novelty_log_weights(counts, 3.0),
        copy_weights(log_w, counts, 0.7),
        composed_log_factor(membership, upper, 20.0),
        layer_desirabilities(basis, frontier, log_w, scales),
    ]
    for row in range(k):
        alone = [
            novelty_log_weights(counts[row : row + 1], 3.0),
            copy_weights(log_w[row : row + 1], counts[row : row + 1], 0.7),
            composed_log_factor(membership, upper[row : row + 1], 20.0),
            layer_desirabilities(basis, frontier, log_w[row : row + 1], scales[row : row + 1]),
        ]
        for together, single in zip(batch, alone, strict=True):
            np.testing.assert_array_equal(together[row], single[0])


@pytest.mark.parametrize("seed", range(6))
def test_base_tasks_compose_novelty_factor_range_scaling_and_weights(seed) -> None:
    """base_tasks against the rules applied one by one in numpy: novelty + factor, range
    scaling from z at the forager (the whole-solve form of range_scaled), offsets and weights;
    a row outside the model is left unscaled, a far row is flagged and returned unscaled; and a
    batch gives each row what it gives alone, bit for bit."""
    rng = np.random.default_rng(seed)
    k, n, m = 4, 9, 3
    counts = rng.integers(0, 30, size=(k, n)).astype(float)
    factor = -rng.random((k, n)) * 50.0
    store = rng.random((6, n)) * (rng.random((6, n)) < 0.7)
    store[5] = 1e-120  # a row whose z underflows: far
    slots = np.array([0, 3, 5, 2])
    here = np.array([2, -1, 4, 7])
    frontier = rng.random(n) * 0.1
    frontier[4] = 0.0
    membership = _membership(rng, n, m)
    beta = 2.5
    log_w, offsets, weights, scales, far = base_tasks(
        counts, factor, here, store, slots, frontier, membership, beta
    )
    for row in range(k):
        want = -beta * (counts[row] - counts[row].min()) + factor[row]
        scale = 1.0
        row_far = False
        if here[row] >= 0:
            basis_row = store[slots[row]]
            spot = here[row]
            if basis_row @ np.exp(want) + frontier[spot] < LOW_DESIRABILITY:
                row_far = True
            else:

                def z_here(shift, basis_row=basis_row, spot=spot, want=want):
                    return (
                        basis_row @ np.exp(want + shift)
                        + math.exp(min(shift, 709.0)) * frontier[spot]
                    )

                want, scale = range_scaled(want, z_here, near_max(membership, want, spot))
        assert far[row] == row_far
        np.testing.assert_allclose(log_w[row], want, rtol=1e-12, atol=1e-9)
        assert scales[row] == pytest.approx(scale, rel=1e-12)
        want_offsets, want_weights = task_weights(log_w[row : row + 1], counts[row : row + 1], beta)
        np.testing.assert_array_equal(offsets[row], want_offsets[0])
        np.testing.assert_array_equal(weights[row], want_weights[0])
        np.testing.assert_allclose(weights[row], np.exp(log_w[row]), rtol=1e-12)
        alone = base_tasks(
            counts[row : row + 1],
            factor[row : row + 1],
            here[row : row + 1],
            store,
            slots[row : row + 1],
            frontier,
            membership,
            beta,
        )
        for together, single in zip((log_w, offsets, weights, scales, far), alone, strict=True):
            np.testing.assert_array_equal(together[row], single[0])
    assert far.tolist() == [False, False, True, False]
    assert scales[1] == 1.0
    np.testing.assert_array_equal(log_w[1], -beta * (counts[1] - counts[1].min()) + factor[1])
    no_factor = base_tasks(counts, np.zeros((0, 0)), here, store, slots, frontier, membership, 0.0)
    np.testing.assert_array_equal(no_factor[0][1], np.zeros(n))


def test_controlled_row_by_hand_and_its_passive_fallback() -> None:
    probs = np.array([0.2, 0.3, 0.5])
    z = np.array([1.0, 2.0, 0.0])
    np.testing.assert_allclose(controlled_row(probs, z), [0.25, 0.75, 0.0])
    np.testing.assert_allclose(controlled_row(probs, np.zeros(3)), probs)
    np.testing.assert_allclose(controlled_row(probs, np.array([np.inf, 1, 1])), probs)


@settings(max_examples=200, deadline=None)
@given(
    weights=arrays(np.float64, st.integers(1, 7), elements=st.floats(0, 10)).filter(
        lambda w: w.sum() > 0
    ),
    uniform=st.floats(0, 1, exclude_max=True),
)
def test_draw_index_never_draws_a_zero_weight_and_inverts_the_cumulative_sum(
    weights, uniform
) -> None:
    index = draw_index(weights, uniform)
    assert weights[index] > 0
    cumulative = np.cumsum(weights)
    target = uniform * cumulative[-1]
    # (or the draw fell through: uniform x total rounded up to the total, as with subnormal
    # weights, and the last positive weight is drawn)
    assert cumulative[index] > target or cumulative[index] == cumulative[-1]
    assert index == 0 or cumulative[index - 1] <= target * (1 + 1e-12)


def test_draw_index_frequencies_match_the_weights() -> None:
    weights = np.array([0.1, 0.0, 0.6, 0.3])
    rng = np.random.default_rng(0)
    draws = np.array([draw_index(weights, rng.random()) for _ in range(40_000)])
    frequencies = np.bincount(draws, minlength=4) / draws.size
    # 4 standard errors of a binomial proportion
    np.testing.assert_allclose(frequencies, weights, atol=4 * np.sqrt(0.25 / draws.size))


@pytest.mark.parametrize("alpha", [0.0, 0.25, 1.0])
def test_behaviour_is_the_passive_and_controlled_mixture(alpha) -> None:
    probs = np.array([0.2, 0.3, 0.5])
    z = np.array([1.0, 4.0, 0.5])
    mixed = alpha * probs + (1 - alpha) * controlled_row(probs, z)
    for uniform in np.linspace(0, 0.999, 37):
        assert behaviour_index(probs, z, alpha, uniform) == draw_index(mixed, uniform)


def test_target_desirability_rows_full_vector_and_frontier() -> None:
    store = np.array([[1.0, 0.5, 0.0], [0.2, 0.3, 0.4]])
    weights = np.array([1.0, 2.0, 3.0])
    slots = np.array([1, -1, 0])
    local = np.array([2, -1, 0])
    frontier = np.array([0.1, 0.0, 0.2])
    counts = np.array([0.0, 0.0, 2.0, 0.0])  # per global state
    targets = np.array([0, 2, 3])
    z = target_desirability(
        store, slots, np.zeros(0), local, frontier, weights, 2.0, counts, targets, 0.5, 1.5, 1.0
    )
    want = [0.2 + 0.6 + 1.2 + 2 * 0.1, 0.5 * 2.0 * math.exp(-3.0), 1.0 + 1.0 + 2 * 0.2]
    np.testing.assert_allclose(z, want, rtol=1e-14)
    # counts in units of 4 (the "relative" form): the frontier's discount reads 2 / 4 visits
    z_units = target_desirability(
        store, slots, np.zeros(0), local, frontier, weights, 2.0, counts, targets, 0.5, 1.5, 4.0
    )
    np.testing.assert_allclose(z_units, [want[0], 0.5 * 2.0 * math.exp(-0.75), want[2]])
    full = np.array([7.0, 8.0, 9.0])
    z_full = target_desirability(
        store, slots, full, local, frontier, weights, 2.0, counts, targets, 0.5, 1.5, 1.0
    )
    # the whole vector already holds Z w + s z_frontier: read as it is
    np.testing.assert_allclose(z_full, [9.0, want[1], 7.0], rtol=1e-14)
    probs = np.array([0.25, 0.25, 0.5])
    for uniform in (0.0, 0.3, 0.7, 0.99):
        assert next_state_index(
            probs,
            0.0,
            uniform,
            store,
            slots,
            np.zeros(0),
            local,
            frontier,
            weights,
            2.0,
            counts,
            targets,
            0.5,
            1.5,
            1.0,
        ) == behaviour_index(probs, z, 0.0, uniform)
