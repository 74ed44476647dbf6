"""First-exit solves, optimal control and sampling (E1-E4, log space).

Every check compares against an independent reference: a hand computation, Todorov's form of (E1)
solved densely with numpy, the power iteration (E4), a log-space Thomas sweep of the corridor
recurrence, the analytic decay rate of z along a corridor (docs/algorithm.md, section 1), or
Monte Carlo.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from lmdp_factories import (
    chain_lmdps,
    corridor_log_desirability,
    dense_blocks,
    dense_desirability,
    grid_lmdp,
    grid_lmdps,
    lazy_corridor,
    random_chain,
    random_grid,
)

from mlmdp_marl import (
    LMDP,
    ConvergenceWarning,
    LMDPSolution,
    factorize,
    optimal_policy,
    policy_row,
    power_iteration,
    sample_next_state,
    solve_desirability,
)
from mlmdp_marl.solve import SWEEP_BAND, SWEEP_MARGIN, _log_sweep

PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _corridor_rate(reward: float = -0.1) -> float:
    """rho < 1 with rho + 1/rho = 3/q - 1, q = exp(r) (the lazy chain's decay rate)."""
    b = 3.0 / math.exp(reward) - 1.0
    return (b - math.sqrt(b * b - 4.0)) / 2.0


# --------------------------------------------------------------------------------------------
# Hand computations
# --------------------------------------------------------------------------------------------


def test_one_interior_state_by_hand():
    # state 0 stays with 1/2 and exits to 1 with 1/2; r = -1, r_b = -0.5, lambda = 1:
    # z = m (z/2 + q/2)  =>  z = m q / (2 - m)
    P = np.array([[0.5, 0.5], [0.0, 1.0]])
    lmdp = LMDP(P, [-1.0, -0.5], [1])
    m, q = math.exp(-1.0), math.exp(-0.5)
    solution = solve_desirability(lmdp)
    np.testing.assert_allclose(solution.desirability, [m * q / (2 - m), q], rtol=1e-15)
    np.testing.assert_allclose(solution.log_desirability, np.log([m * q / (2 - m), q]))
    assert solution.method == "lu" and solution.n_iter == 1 and solution.converged


def test_two_state_corridor_by_hand_with_temperature():
    # exit 0 <- 1 <-> 2 -> exit 3, every step 1/2; r_i = -1, lambda = 2, exits r_b = (0, -2):
    # with m = e^{-1/2}, q = (1, e^{-1}):  z1 = m/2 (q0 + z2),  z2 = m/2 (z1 + q3)
    P = np.zeros((4, 4))
    P[1, [0, 2]] = 0.5
    P[2, [1, 3]] = 0.5
    lmdp = LMDP(P, [0.0, -1.0, -1.0, -2.0], [0, 3], temperature=2.0)
    m, q0, q3 = math.exp(-0.5), 1.0, math.exp(-1.0)
    h = m / 2
    z1 = (h * q0 + h * h * q3) / (1 - h * h)
    z2 = h * (z1 + q3)
    np.testing.assert_allclose(solve_desirability(lmdp).desirability, [q0, z1, z2, q3], rtol=1e-14)


def test_corridor_matches_the_thomas_reference():
    lmdp = lazy_corridor(40, reward=-0.3, temperature=0.5, goal_reward=-0.2)
    expected = corridor_log_desirability(40, reward=-0.3, temperature=0.5, goal_reward=-0.2)
    np.testing.assert_allclose(solve_desirability(lmdp).log_desirability, expected, atol=1e-12)


def test_minus_infinity_exit_has_zero_desirability():
    lmdp = lazy_corridor(6, left_exit_reward=-np.inf)
    solution = solve_desirability(lmdp)
    assert solution.desirability[0] == 0.0 and solution.log_desirability[0] == -np.inf
    expected = corridor_log_desirability(6, left="zero_exit")
    np.testing.assert_allclose(solution.log_desirability[1:], expected[1:], atol=1e-13)


# --------------------------------------------------------------------------------------------
# Solve = power iteration = Todorov's form
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("temperature", [1.0, 0.4])
def test_solve_equals_power_iteration_and_todorov_form(seed, temperature):
    rng = np.random.default_rng(seed)
    lmdp = random_chain(
        30,
        rng,
        n_boundary=2,
        long_range_edges=5,
        reward_range=(-0.5, -0.01),
        temperature=temperature,
    )
    solution = solve_desirability(lmdp)
    power = power_iteration(lmdp)
    dense = dense_desirability(lmdp)  # Todorov's form of (E1), numpy dense
    assert power.converged and power.method == "power"
    np.testing.assert_allclose(solution.desirability, power.desirability, rtol=1e-10, atol=0)
    np.testing.assert_allclose(solution.desirability, dense, rtol=1e-12, atol=0)
    np.testing.assert_allclose(power.log_desirability, np.log(dense), rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 3])
def test_power_iteration_count_follows_the_spectral_radius(seed):
    rng = np.random.default_rng(seed)
    lmdp = random_chain(30, rng, n_boundary=2, long_range_edges=5, reward_range=(-0.5, -0.01))
    interior, _, P_II, _ = dense_blocks(lmdp)
    m = np.exp(np.asarray(lmdp.state_reward)[interior])
    spectral_radius = np.max(np.abs(np.linalg.eigvals(m[:, None] * P_II)))
    predicted = math.log(1e-12) / math.log(spectral_radius)
    n_iter = power_iteration(lmdp, rtol=1e-12).n_iter
    assert 0.7 * predicted < n_iter < 1.5 * predicted


def test_power_iteration_increases_monotonically_from_zero():
    rng = np.random.default_rng(5)
    lmdp = random_chain(20, rng, n_boundary=1)
    exact = dense_desirability(lmdp)
    previous = np.zeros(lmdp.n_states)
    for n in (1, 2, 5, 20):
        with pytest.warns(ConvergenceWarning, match="max_iter"):
            partial = power_iteration(lmdp, max_iter=n)
        assert not partial.converged and partial.n_iter == n
        z = partial.desirability[lmdp.interior_states]
        assert np.all(z >= previous[lmdp.interior_states]) and np.all(
            z <= exact[lmdp.interior_states]
        )
        previous = partial.desirability


def test_many_right_hand_sides_at_once():
    rng = np.random.default_rng(7)
    lmdp = random_chain(25, rng, n_boundary=3, long_range_edges=4)
    Q = rng.uniform(0.0, 1.0, size=(3, 4))
    Q[:, 0] = [1.0, 0.0, 0.0]
    solution = solve_desirability(lmdp, Q)
    assert solution.desirability.shape == (25, 4) and solution.log_desirability.shape == (25, 4)
    np.testing.assert_allclose(solution.desirability, dense_desirability(lmdp, Q), rtol=1e-12)
    np.testing.assert_allclose(
        power_iteration(lmdp, Q).desirability, dense_desirability(lmdp, Q), rtol=1e-10
    )


def test_default_boundary_desirability_is_exp_of_exit_reward():
    rng = np.random.default_rng(8)
    lmdp = random_chain(12, rng, n_boundary=2, temperature=0.3)
    q = np.exp(np.asarray(lmdp.state_reward)[lmdp.boundary_states] / 0.3)
    np.testing.assert_array_equal(
        solve_desirability(lmdp).desirability, solve_desirability(lmdp, q).desirability
    )


def test_factorization_is_reusable_and_tied_to_its_lmdp():
    rng = np.random.default_rng(9)
    lmdp = random_chain(20, rng, n_boundary=2)
    factorization = factorize(lmdp)
    for _ in range(3):
        q = rng.uniform(0.1, 1.0, size=2)
        solution = solve_desirability(lmdp, q, factorization=factorization)
        np.testing.assert_allclose(solution.desirability, dense_desirability(lmdp, q), rtol=1e-12)
    twin = random_chain(20, np.random.default_rng(9), n_boundary=2)  # equal, but another object
    with pytest.raises(ValueError, match="factorization"):
        solve_desirability(twin, factorization=factorization)


def test_solution_is_frozen_and_reports_cost_to_go():
    solution = solve_desirability(lazy_corridor(5))
    assert isinstance(solution, LMDPSolution)
    with pytest.raises(dataclasses.FrozenInstanceError):
        solution.desirability = None
    np.testing.assert_array_equal(solution.cost_to_go, -solution.log_desirability)


# --------------------------------------------------------------------------------------------
# Iterative method
# --------------------------------------------------------------------------------------------


def test_iterative_agrees_with_lu_on_a_2000_state_grid():
    side = 45  # 2025 states, one goal in a corner: z spans 20 orders of magnitude
    lmdp = grid_lmdp(side, side, [side * side - 1], reward=-0.1)
    lu = solve_desirability(lmdp, method="lu")
    z = lu.desirability
    assert lu.method == "lu" and z.min() < 1e-15
    # the plain BiCGSTAB solve is normwise accurate: relative accuracy only near max z
    plain = solve_desirability(lmdp, method="iterative", log_space=False)
    assert plain.method == "iterative" and plain.converged and plain.n_iter > 1
    near_max = z > 1e-6 * z.max()
    np.testing.assert_allclose(plain.desirability[near_max], z[near_max], rtol=1e-7, atol=0)
    # by default its zeros are detected as underflow and the exact sweep takes over
    iterative = solve_desirability(lmdp, method="iterative")
    assert iterative.method == "sweep" and iterative.converged and iterative.n_iter > 1
    keep = z > 1e-100
    np.testing.assert_allclose(iterative.desirability[keep], z[keep], rtol=1e-8, atol=0)
    factorization = factorize(lmdp, method="iterative")
    again = solve_desirability(lmdp, factorization=factorization)
    np.testing.assert_allclose(again.desirability[keep], z[keep], rtol=1e-8, atol=0)


@pytest.mark.xfail(
    strict=True,
    reason="BUG (accuracy): BiCGSTAB stops on the normwise relative residual (rtol=1e-12), which "
    "gives no relative accuracy for small desirabilities: on this 45x45 random grid with 3 exits "
    "z spans 1e-15..0.37 and states near 1e-15 are off by ~30% although converged=True",
)
def test_iterative_agrees_with_lu_on_a_random_2000_state_grid():
    lmdp = random_grid(45, 45, np.random.default_rng(1), n_boundary=3, reward_range=(-0.5, -0.01))
    lu = solve_desirability(lmdp, method="lu")
    iterative = solve_desirability(lmdp, method="iterative")
    assert iterative.converged
    z = lu.desirability
    keep = z > 1e-100
    np.testing.assert_allclose(iterative.desirability[keep], z[keep], rtol=1e-8, atol=0)


def test_iterative_warns_when_it_hits_max_iter():
    lmdp = grid_lmdp(10, 10, [99], reward=-0.01)
    factorization = factorize(lmdp, method="iterative", max_iter=1)
    with pytest.warns(ConvergenceWarning, match="BiCGSTAB"):
        solution = solve_desirability(lmdp, factorization=factorization)
    assert not solution.converged


# --------------------------------------------------------------------------------------------
# Underflow: log-space solves (docs/algorithm.md, section 1)
# --------------------------------------------------------------------------------------------


def test_ten_thousand_state_corridor_in_log_space():
    n = 10_000
    lmdp = lazy_corridor(n, reward=-0.1)
    log_z = solve_desirability(lmdp).log_desirability
    assert np.all(np.isfinite(log_z))
    assert (log_z.max() - log_z.min()) / math.log(10) > 2000  # > 300 orders of magnitude
    # bulk slope: log z(s+1) - log z(s) = -log(rho), far from the wall and from the goal
    steps = np.diff(log_z)[500 : n - 500]
    np.testing.assert_allclose(steps, -math.log(_corridor_rate(-0.1)), rtol=0, atol=1e-9)
    # the whole profile against the log-space Thomas sweep
    np.testing.assert_allclose(log_z, corridor_log_desirability(n), rtol=0, atol=1e-9)


def test_underflowing_desirability_is_consistent_with_its_log():
    n = 1500  # z reaches exp(-831) < 1e-308
    solution = solve_desirability(lazy_corridor(n))
    expected = corridor_log_desirability(n)
    assert expected.min() < math.log(1e-308)
    np.testing.assert_allclose(solution.log_desirability, expected, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(solution.desirability, np.exp(solution.log_desirability))
    assert solution.desirability[0] == 0.0  # underflowed, as documented


def test_log_space_with_a_second_weak_exit():
    # the left exit (log z = -500) dominates the left 4,000 states, the goal the rest
    n = 10_000
    lmdp = lazy_corridor(n, left_exit_reward=-500.0)
    log_z = solve_desirability(lmdp).log_desirability
    from_goal = corridor_log_desirability(n, left="zero_exit")
    from_left = corridor_log_desirability(n, left="zero_exit", goal_reward=-500.0)[::-1]
    assert np.sum(from_left > from_goal) > 4000
    np.testing.assert_allclose(log_z, np.logaddexp(from_goal, from_left), rtol=0, atol=1e-9)


def test_log_desirability_of_a_very_undesirable_exit_is_its_reward():
    lmdp = lazy_corridor(1500, left_exit_reward=-800.0)
    assert solve_desirability(lmdp).log_desirability[0] == -800.0


def test_log_space_keeps_an_exit_whose_desirability_underflows():
    n = 1500
    lmdp = lazy_corridor(n, left_exit_reward=-800.0)
    log_z = solve_desirability(lmdp).log_desirability
    from_goal = corridor_log_desirability(n, left="zero_exit")
    from_left = corridor_log_desirability(n, left="zero_exit", goal_reward=-800.0)[::-1]
    np.testing.assert_allclose(log_z[1:], np.logaddexp(from_goal, from_left)[1:], rtol=0, atol=1e-9)


def test_forced_log_space_on_a_small_problem_matches_dense():
    rng = np.random.default_rng(11)
    lmdp = random_grid(6, 7, rng, n_boundary=3)
    solution = solve_desirability(lmdp, log_space=True)
    np.testing.assert_allclose(
        solution.log_desirability, np.log(dense_desirability(lmdp)), rtol=0, atol=1e-12
    )


# --------------------------------------------------------------------------------------------
# Optimal policy
# --------------------------------------------------------------------------------------------


def _policy_checks(lmdp: LMDP, policy: sp.csr_array) -> None:
    """Rows sum to one, entries >= 0, support inside the passive support, exits absorb.

    Sparse throughout, so that it runs on the 10,000-state corridor.
    """
    assert isinstance(policy, sp.csr_array) and policy.shape == (lmdp.n_states, lmdp.n_states)
    assert np.all(policy.data >= 0)
    np.testing.assert_allclose(policy.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    interior = lmdp.interior_states
    support = sp.csr_array(policy[interior] != 0, dtype=np.float64)
    passive_support = sp.csr_array(lmdp.passive_dynamics[interior] != 0, dtype=np.float64)
    outside = support - support.multiply(passive_support)
    assert sp.csr_array(outside).count_nonzero() == 0
    boundary_rows = sp.csr_array(policy[lmdp.boundary_states])
    np.testing.assert_array_equal(
        boundary_rows[:, lmdp.boundary_states].toarray(), np.eye(lmdp.n_boundary)
    )


@pytest.mark.parametrize("temperature", [1.0, 0.5, 3.0])
@pytest.mark.parametrize("kind", ["chain", "grid"])
def test_bellman_residual_of_the_optimal_policy(kind, temperature):
    rng = np.random.default_rng(12)
    if kind == "chain":
        lmdp = random_chain(30, rng, n_boundary=3, long_range_edges=6, temperature=temperature)
    else:
        lmdp = random_grid(5, 6, rng, n_boundary=2, temperature=temperature)
    solution = solve_desirability(lmdp)
    a = optimal_policy(lmdp, solution.log_desirability).toarray()
    P = lmdp.passive_dynamics.toarray()
    V = temperature * solution.log_desirability
    r = np.asarray(lmdp.state_reward)
    np.testing.assert_allclose(V[lmdp.boundary_states], r[lmdp.boundary_states], atol=1e-12)
    for s in lmdp.interior_states:
        support = P[s] > 0
        kl = np.sum(a[s, support] * np.log(a[s, support] / P[s, support]))
        right = r[s] + a[s] @ V - temperature * kl
        assert abs(V[s] - right) < 1e-10, (s, V[s], right)


def test_optimal_policy_matches_the_dense_formula():
    rng = np.random.default_rng(13)
    lmdp = random_chain(20, rng, n_boundary=2, long_range_edges=8)
    z = dense_desirability(lmdp)
    P = lmdp.passive_dynamics.toarray()
    expected = P * z[None, :]
    expected /= expected.sum(axis=1, keepdims=True)
    policy = optimal_policy(lmdp, solve_desirability(lmdp).log_desirability)
    _policy_checks(lmdp, policy)
    interior = lmdp.interior_states
    np.testing.assert_allclose(policy.toarray()[interior], expected[interior], rtol=1e-12, atol=0)
    for s in interior:
        states = np.flatnonzero(P[s])
        np.testing.assert_allclose(
            policy_row(states, P[s, states], np.log(z)), expected[s, states], rtol=1e-12
        )


def test_optimal_policy_is_analytic_in_the_bulk_of_a_long_corridor():
    # where z underflows: a*(s-1, s, s+1 | s) = q/3 (rho, 1, 1/rho)
    n = 10_000
    lmdp = lazy_corridor(n, reward=-0.1)
    policy = optimal_policy(lmdp, solve_desirability(lmdp).log_desirability)
    _policy_checks(lmdp, policy)
    rho, q = _corridor_rate(-0.1), math.exp(-0.1)
    expected = q / 3 * np.array([rho, 1.0, 1.0 / rho])
    for s in (600, 2000, 5000, 9000):
        np.testing.assert_allclose(policy[[s], [s - 1, s, s + 1]], expected, rtol=1e-9)
        assert policy[[s], :].nnz == 3


def test_policy_falls_back_to_passive_where_nothing_desirable_is_reachable():
    # 0 = exit with r = -inf, 1 -> {0, 1}, 2 -> {1, 2, 3}, 3 = goal: G[z](1) = 0
    P = np.zeros((4, 4))
    P[1, [0, 1]] = 0.5
    P[2, [1, 2, 3]] = [0.3, 0.3, 0.4]
    lmdp = LMDP(P, [-np.inf, -0.5, -0.5, 0.0], [0, 3])
    solution = solve_desirability(lmdp)
    assert solution.desirability[1] == 0.0 and solution.log_desirability[1] == -np.inf
    policy = optimal_policy(lmdp, solution.log_desirability)
    _policy_checks(lmdp, policy)
    np.testing.assert_array_equal(policy.toarray()[1], [0.5, 0.5, 0.0, 0.0])
    z2 = solution.desirability[2]
    np.testing.assert_allclose(policy.toarray()[2], [0, 0, 0.3 * z2, 0.4] / (0.3 * z2 + 0.4))
    np.testing.assert_allclose(
        policy_row(np.array([0, 1]), np.array([0.2, 0.6]), solution.log_desirability),
        [0.25, 0.75],
        rtol=1e-15,
    )


@pytest.mark.parametrize("scale", [0.25, 3.0, 40.0])
def test_temperature_gauge_leaves_the_policy_unchanged(scale):
    rng = np.random.default_rng(14)
    lmdp = random_grid(5, 5, rng, n_boundary=2, temperature=0.8)
    scaled = LMDP(
        lmdp.passive_dynamics,
        scale * np.asarray(lmdp.state_reward),
        lmdp.boundary_states,
        scale * 0.8,
    )
    a = optimal_policy(lmdp, solve_desirability(lmdp).log_desirability).toarray()
    b = optimal_policy(scaled, solve_desirability(scaled).log_desirability).toarray()
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    ("log_z", "match"),
    [
        (np.zeros(4), r"log_desirability must have shape \(6,\)"),
        (np.zeros((6, 2)), "log_desirability must have shape"),
        (np.full(6, np.nan), "log_desirability must not hold NaN"),
        (np.full(6, np.inf), r"log_desirability must not hold NaN or \+inf"),
    ],
    ids=["short", "2-D", "NaN", "+inf"],
)
def test_optimal_policy_bad_input(log_z, match):
    with pytest.raises(ValueError, match=match):
        optimal_policy(lazy_corridor(5), log_z)


# --------------------------------------------------------------------------------------------
# sample_next_state
# --------------------------------------------------------------------------------------------


def test_sample_next_state_frequencies_match_the_row():
    probs = np.array([0.05, 0.15, 0.3, 0.1, 0.4])
    states = np.array([0, 2, 3, 6, 7])
    policy = sp.csr_array((probs, (np.full(5, 1), states)), shape=(8, 8))
    rng = np.random.default_rng(15)
    n = 20_000
    draws = np.array([sample_next_state(policy, 1, rng) for _ in range(n)])
    assert set(np.unique(draws)) <= set(states.tolist())
    frequencies = np.array([np.mean(draws == s) for s in states])
    standard_error = np.sqrt(probs * (1 - probs) / n)
    assert np.all(np.abs(frequencies - probs) < 4 * standard_error), (frequencies, probs)


def test_sample_next_state_is_reproducible():
    lmdp = lazy_corridor(6)
    policy = optimal_policy(lmdp, solve_desirability(lmdp).log_desirability)

    def draws(seed: int) -> list[int]:
        rng = np.random.default_rng(seed)
        return [sample_next_state(policy, 3, rng) for _ in range(200)]

    assert draws(17) == draws(17)  # same seed, same draws
    assert draws(17) != draws(18)
    assert set(draws(17)) == {2, 3, 4}  # the support of a*(.|3)
    # boundary rows of the optimal policy absorb
    assert sample_next_state(policy, 6, np.random.default_rng(0)) == 6


def test_sample_next_state_bad_input():
    policy = sp.csr_array(np.array([[0.0, 1.0], [0.0, 0.0]]))
    with pytest.raises(TypeError, match="rng"):
        sample_next_state(policy, 0, 0)
    with pytest.raises(TypeError, match="rng"):
        sample_next_state(policy, 0, np.random.RandomState(0))
    with pytest.raises(ValueError, match="row 1 is empty"):
        sample_next_state(policy, 1, np.random.default_rng(0))


# --------------------------------------------------------------------------------------------
# Bad input to the solvers
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "values",
    [[1.0], np.ones((2, 1, 1)), 1.0, np.ones((3, 2))],
    ids=["short", "3-D", "scalar", "wrong-rows"],
)
def test_boundary_desirability_wrong_shape(values):
    lmdp = lazy_corridor(4, left_exit_reward=-1.0)
    with pytest.raises(ValueError, match=r"boundary_desirability must have shape \(2,\)"):
        solve_desirability(lmdp, values)
    with pytest.raises(ValueError, match="boundary_desirability must have shape"):
        power_iteration(lmdp, values)


@pytest.mark.parametrize(
    "values", [[1.0, -0.5], [1.0, np.nan], [np.inf, 1.0]], ids=["negative", "NaN", "inf"]
)
def test_boundary_desirability_bad_values(values):
    lmdp = lazy_corridor(4, left_exit_reward=-1.0)
    with pytest.raises(ValueError, match="boundary_desirability must be finite and non-negative"):
        solve_desirability(lmdp, values)


def test_solver_argument_checks():
    lmdp = lazy_corridor(4, left_exit_reward=-1.0)
    with pytest.raises(TypeError, match="lmdp must be an LMDP"):
        solve_desirability("not an lmdp")
    with pytest.raises(TypeError, match="lmdp must be an LMDP"):
        factorize(np.eye(3))
    with pytest.raises(ValueError, match="method must be"):
        solve_desirability(lmdp, method="cholesky")
    with pytest.raises(ValueError, match="method must be"):
        factorize(lmdp, method="dense")
    with pytest.raises(ValueError, match="log_space"):
        solve_desirability(lmdp, np.eye(2), log_space=True)


def test_all_boundary_lmdp_solves_to_its_exit_desirabilities():
    lmdp = LMDP(sp.csr_array((2, 2)), [0.0, -1.0], [0, 1])
    np.testing.assert_allclose(solve_desirability(lmdp).desirability, [1.0, math.exp(-1.0)])


# --------------------------------------------------------------------------------------------
# Properties on random chains and grids
# --------------------------------------------------------------------------------------------


@PROPERTY
@given(chain_lmdps() | grid_lmdps())
def test_property_solve_agrees_with_dense_numpy(lmdp):
    solution = solve_desirability(lmdp)
    dense = dense_desirability(lmdp)
    np.testing.assert_allclose(solution.desirability, dense, rtol=1e-10, atol=0)
    with np.errstate(divide="ignore"):
        np.testing.assert_allclose(solution.log_desirability, np.log(dense), rtol=0, atol=1e-10)


@PROPERTY
@given(chain_lmdps() | grid_lmdps())
def test_property_policy_rows_are_distributions_inside_the_passive_support(lmdp):
    solution = solve_desirability(lmdp)
    policy = optimal_policy(lmdp, solution.log_desirability)
    _policy_checks(lmdp, policy)
    # where G[z](s) > 0 the policy is P z / G[z]; where it is 0, the passive row
    P = lmdp.passive_dynamics.toarray()
    z = dense_desirability(lmdp)
    G = P @ z
    A = policy.toarray()
    for s in lmdp.interior_states:
        expected = P[s] * z / G[s] if G[s] > 0 else P[s]
        np.testing.assert_allclose(A[s], expected, rtol=1e-10, atol=1e-300)


def test_nothing_desirable_anywhere():
    lmdp = lazy_corridor(5, goal_reward=-np.inf)
    solution = solve_desirability(lmdp)
    np.testing.assert_array_equal(solution.desirability, 0.0)
    np.testing.assert_array_equal(solution.log_desirability, -np.inf)
    policy = optimal_policy(lmdp, solution.log_desirability)
    np.testing.assert_array_equal(policy.toarray()[:5], lmdp.passive_dynamics.toarray()[:5])


# --------------------------------------------------------------------------------------------
# The windowed log sweep
# --------------------------------------------------------------------------------------------


def _log_bellman_residual(lmdp: LMDP, log_z: np.ndarray) -> float:
    """max |log z_i - r_i/lambda - logsumexp_j(log p(j|i) + log z_j)| over interior states."""
    rows = sp.csr_array(lmdp.passive_dynamics[lmdp.interior_states])
    logits = np.log(rows.data) + log_z[rows.indices]
    starts = rows.indptr[:-1]
    peak = np.maximum.reduceat(logits, starts)
    counts = np.diff(rows.indptr)
    total = np.add.reduceat(np.exp(logits - np.repeat(peak, counts)), starts)
    reward = np.asarray(lmdp.state_reward)[lmdp.interior_states] / lmdp.temperature
    return float(np.max(np.abs(log_z[lmdp.interior_states] - reward - peak - np.log(total))))


def _sweep(lmdp: LMDP, **options) -> np.ndarray:
    log_boundary = np.asarray(lmdp.state_reward)[lmdp.boundary_states] / lmdp.temperature
    return _log_sweep(lmdp, log_boundary, **options)


def test_windowed_sweep_on_a_grid_where_z_underflows():
    side = 150
    lmdp = grid_lmdp(side, side, [0], reward=-2.0)
    record: list = []
    log_z = _sweep(lmdp, initial_radius=8, record=record)
    assert np.all(np.isfinite(log_z)) and log_z.min() < -745  # z underflows float64
    windows = [r["window"] for r in record if not r["redone"]]
    assert len(windows) > 2 and max(windows) < 0.75 * lmdp.n_interior  # no window is the grid
    unwindowed = _sweep(lmdp, initial_radius=lmdp.n_states)  # one window: every unknown state
    np.testing.assert_allclose(log_z, unwindowed, rtol=0, atol=1e-11)
    assert _log_bellman_residual(lmdp, log_z) < 1e-11
    default = solve_desirability(lmdp)
    assert default.method == "sweep"
    np.testing.assert_allclose(default.log_desirability, log_z, rtol=0, atol=1e-11)


@pytest.mark.parametrize("seed", [0, 1])
def test_windowed_sweep_on_a_chain_with_long_range_jumps(seed):
    rng = np.random.default_rng(seed)
    lmdp = random_chain(2000, rng, n_boundary=2, long_range_edges=20, reward_range=(-6.0, -2.0))
    log_z = _sweep(lmdp, initial_radius=2)
    assert np.all(np.isfinite(log_z)) and log_z.min() < -745
    unwindowed = _sweep(lmdp, initial_radius=lmdp.n_states)
    np.testing.assert_allclose(log_z, unwindowed, rtol=0, atol=1e-11)
    assert _log_bellman_residual(lmdp, log_z) < 1e-11


def test_too_small_a_window_is_detected_and_enlarged():
    n = 3000
    lmdp = lazy_corridor(n, reward=-0.1)
    record: list = []
    log_z = _sweep(lmdp, initial_radius=1, record=record)
    redone = [r for r in record if r["redone"]]
    assert redone and redone[0]["radius"] == 1
    radii = [r["radius"] for r in record[: len(redone) + 1]]
    assert radii == [2**k for k in range(len(redone) + 1)]  # doubled until the band is certified
    assert all(r["accepted"] == 0 or r["outer"] + SWEEP_MARGIN > -SWEEP_BAND / 2 for r in redone)
    np.testing.assert_allclose(log_z, corridor_log_desirability(n), rtol=0, atol=1e-11)


def test_explicit_log_space_goes_straight_to_the_sweep():
    n = 2000
    lmdp = lazy_corridor(n, reward=-0.1)
    solution = solve_desirability(lmdp, log_space=True)
    assert solution.method == "sweep"
    np.testing.assert_allclose(
        solution.log_desirability, corridor_log_desirability(n), rtol=0, atol=1e-11
    )
