"""Z-learning (E5-E7).

References: hand computations of single updates, the exact first-exit solve (E2) as the fixed
point, the full basis (E11) as the fixed point of the multitask update (E7) in expectation, and
Monte-Carlo frequencies of the sampled transitions.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.sparse as sp
from lmdp_factories import lazy_corridor, random_chain

from mlmdp_marl import optimal_policy, solve_desirability, solve_full_basis
from mlmdp_marl.zlearning import (
    Transitions,
    ZLearningResult,
    learning_rate,
    multitask_z_update,
    sample_transitions,
    z_learning,
    z_update,
)

# --------------------------------------------------------------------------------------------
# Single updates
# --------------------------------------------------------------------------------------------


def test_learning_rate_by_hand():
    assert learning_rate(0) == 1.0
    assert learning_rate(50) == 0.5
    assert learning_rate(150, constant=50.0) == 0.25
    assert learning_rate(3, constant=1.0) == 0.25
    np.testing.assert_array_equal(learning_rate(np.array([0, 50, 450])), [1.0, 0.5, 0.1])
    for constant in (0.0, -1.0):
        with pytest.raises(ValueError, match="constant"):
            learning_rate(1, constant=constant)


def test_z_update_by_hand():
    # (E5): (1 - eta) z + eta exp(r / lambda) z'
    assert z_update(0.5, 0.8, reward=-0.2, learning_rate=0.1) == pytest.approx(
        0.9 * 0.5 + 0.1 * math.exp(-0.2) * 0.8, rel=1e-15
    )
    # (E6) with temperature 0.5 and importance weight p/u = 1.5
    assert z_update(
        0.5, 0.8, reward=-0.2, learning_rate=0.1, temperature=0.5, importance_weight=1.5
    ) == pytest.approx(0.9 * 0.5 + 0.1 * math.exp(-0.4) * 1.5 * 0.8, rel=1e-15)
    # eta = 1 replaces the estimate by the target
    assert z_update(0.3, 0.6, reward=-1.0, learning_rate=1.0) == pytest.approx(
        math.exp(-1.0) * 0.6, rel=1e-15
    )


def test_multitask_z_update_by_hand_with_virtual_exits():
    row = np.array([0.5, 0.2, 0.0])
    row_next = np.array([0.4, 0.9, 0.1])
    virtual_target = np.array([0.0, 0.03, 0.02])  # sum_v p~(v|s) Q[v, :]
    out = multitask_z_update(
        row,
        row_next,
        reward=-0.3,
        learning_rate=0.25,
        temperature=1.5,
        importance_weight=2.0,
        virtual_mass=0.05,
        virtual_target=virtual_target,
    )
    m = math.exp(-0.2)
    expected = 0.75 * row + 0.25 * m * (0.95 * 2.0 * row_next + virtual_target)
    np.testing.assert_allclose(out, expected, rtol=1e-15)
    assert out is not row and row.tolist() == [0.5, 0.2, 0.0]  # a new row, input untouched


def test_multitask_update_equals_single_task_update_per_column():
    rng = np.random.default_rng(0)
    for _ in range(200):
        row, row_next = rng.random(4), rng.random(4)
        kwargs = dict(
            reward=-2.0 * rng.random(), learning_rate=rng.random(), temperature=0.5 + rng.random()
        )
        multitask = multitask_z_update(row, row_next, **kwargs)
        single = [z_update(row[j], row_next[j], **kwargs) for j in range(4)]
        np.testing.assert_array_equal(multitask, single)
        weight = 3.0 * rng.random()
        multitask = multitask_z_update(row, row_next, importance_weight=weight, **kwargs)
        single = [
            z_update(row[j], row_next[j], importance_weight=weight, **kwargs) for j in range(4)
        ]
        np.testing.assert_allclose(multitask, single, rtol=5e-16, atol=0)


def test_multitask_update_with_importance_weight_is_bitwise_the_single_task_update():
    rng = np.random.default_rng(1)
    for _ in range(200):
        row, row_next = rng.random(4), rng.random(4)
        kwargs = dict(
            reward=-2.0 * rng.random(),
            learning_rate=rng.random(),
            importance_weight=3.0 * rng.random(),
        )
        multitask = multitask_z_update(row, row_next, **kwargs)
        single = [z_update(row[j], row_next[j], **kwargs) for j in range(4)]
        np.testing.assert_array_equal(multitask, single)


@pytest.mark.parametrize("behaviour", ["passive", "random"])
def test_full_basis_is_the_fixed_point_of_the_multitask_update_in_expectation(behaviour):
    """E7 with virtual copies: E_u[update(Z[s], Z[s'])] = Z[s] for the exact full basis."""
    lmdp = random_chain(8, np.random.default_rng(2), n_boundary=2, temperature=0.7)
    eps = 0.05
    basis, copy_task = solve_full_basis(lmdp, boundary_mass=eps)
    Z = basis.desirability_basis  # rows of the original states: physical interior and exits
    P = lmdp.passive_dynamics.toarray()
    pi = eps / (1.0 + eps)
    rng = np.random.default_rng(3)
    for k, s in enumerate(lmdp.interior_states):
        support = np.flatnonzero(P[s])
        p = P[s, support]
        u = p if behaviour == "passive" else rng.dirichlet(np.ones(support.size))
        virtual_target = np.zeros(basis.n_tasks)
        virtual_target[copy_task[k]] = pi  # Q[copy(s), :] = e_copy, mass pi
        expected_row = np.zeros(basis.n_tasks)
        for s_next, p_next, u_next in zip(support, p, u, strict=True):
            expected_row += u_next * multitask_z_update(
                Z[s],
                Z[s_next],
                reward=lmdp.state_reward[s],
                learning_rate=0.3,
                temperature=lmdp.temperature,
                importance_weight=p_next / u_next,
                virtual_mass=pi,
                virtual_target=virtual_target,
            )
        np.testing.assert_allclose(expected_row, Z[s], rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------------------------
# sample_transitions
# --------------------------------------------------------------------------------------------


def _episodes(transitions: Transitions, is_boundary: np.ndarray) -> list[tuple[int, int]]:
    ends = np.flatnonzero(is_boundary[transitions.states_next])
    starts = np.concatenate([[0], ends[:-1] + 1])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def test_sample_transitions_are_first_exit_episodes():
    lmdp = lazy_corridor(6, left_exit_reward=-1.0)
    is_boundary = np.zeros(lmdp.n_states, dtype=bool)
    is_boundary[lmdp.boundary_states] = True
    transitions = sample_transitions(lmdp, np.random.default_rng(4), n_episodes=300)
    assert transitions.states.dtype == np.int64 and transitions.states_next.dtype == np.int64
    assert np.sum(is_boundary[transitions.states_next]) == 300  # every episode exits once
    assert not np.any(is_boundary[transitions.states])
    assert transitions.states_next[-1] in lmdp.boundary_states
    P = lmdp.passive_dynamics.toarray()
    assert np.all(P[transitions.states, transitions.states_next] > 0)
    np.testing.assert_array_equal(transitions.importance_weights, 1.0)
    for start, end in _episodes(transitions, is_boundary):  # episodes are contiguous paths
        np.testing.assert_array_equal(
            transitions.states[start + 1 : end + 1], transitions.states_next[start:end]
        )
    first = [transitions.states[start] for start, _ in _episodes(transitions, is_boundary)]
    assert set(first) == set(lmdp.interior_states.tolist())  # uniform starts cover all states


def test_sample_transitions_start_states_and_max_steps():
    lmdp = lazy_corridor(30)
    transitions = sample_transitions(
        lmdp, np.random.default_rng(5), n_episodes=40, start_states=np.array([0]), max_steps=7
    )
    assert transitions.states.size <= 40 * 7
    assert transitions.states[0] == 0
    # starting 30 steps from the goal, no episode of 7 steps can exit: 40 truncated episodes
    assert transitions.states.size == 280
    np.testing.assert_array_equal(transitions.states[::7], 0)


def test_sample_transitions_frequencies_match_the_passive_row():
    lmdp = random_chain(5, np.random.default_rng(6), boundary_states=np.array([4]))
    P = lmdp.passive_dynamics.toarray()
    transitions = sample_transitions(lmdp, np.random.default_rng(7), n_episodes=3000)
    for s in lmdp.interior_states:
        nexts = transitions.states_next[transitions.states == s]
        n = nexts.size
        assert n > 2000
        freq = np.bincount(nexts, minlength=lmdp.n_states) / n
        standard_error = np.sqrt(P[s] * (1 - P[s]) / n)
        assert np.all(np.abs(freq - P[s]) <= 4 * standard_error + 1e-12), (s, freq, P[s])


def test_sample_transitions_with_a_behaviour_policy():
    lmdp = lazy_corridor(6, reward=-0.5)
    P = lmdp.passive_dynamics.toarray()
    U = np.array(P)
    U[lmdp.interior_states] = 0.0
    for s in lmdp.interior_states:  # lean right: (0.1, 0.3, 0.6) on (s-1, s, s+1)
        for t, p in ((s - 1, 0.1), (s, 0.3), (s + 1, 0.6)):
            U[s, max(t, 0)] += p
    transitions = sample_transitions(
        lmdp, np.random.default_rng(8), n_episodes=2000, behaviour=sp.csr_array(U)
    )
    s, t = transitions.states, transitions.states_next
    np.testing.assert_allclose(transitions.importance_weights, P[s, t] / U[s, t], rtol=1e-15)
    # state 3: behaviour frequencies, not passive ones
    nexts = t[s == 3]
    freq = np.bincount(nexts, minlength=lmdp.n_states)[[2, 3, 4]] / nexts.size
    standard_error = np.sqrt(np.array([0.1, 0.3, 0.6]) * np.array([0.9, 0.7, 0.4]) / nexts.size)
    assert np.all(np.abs(freq - [0.1, 0.3, 0.6]) < 4 * standard_error)
    # wall state 0 under u: stays with 0.4, right with 0.6; p/u = (2/3)/0.4 and (1/3)/0.6
    w0 = transitions.importance_weights[(s == 0) & (t == 0)]
    np.testing.assert_allclose(w0, (2 / 3) / 0.4, rtol=1e-15)


def test_sample_transitions_is_reproducible():
    lmdp = lazy_corridor(8)
    a = sample_transitions(lmdp, np.random.default_rng(9), n_episodes=50)
    b = sample_transitions(lmdp, np.random.default_rng(9), n_episodes=50)
    c = sample_transitions(lmdp, np.random.default_rng(10), n_episodes=50)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.states_next, b.states_next)
    assert not (a.states.size == c.states.size and np.array_equal(a.states, c.states))


def test_sample_transitions_bad_input():
    lmdp = lazy_corridor(4)
    with pytest.raises(TypeError, match="rng"):
        sample_transitions(lmdp, 0, n_episodes=1)
    with pytest.raises(ValueError, match=r"behaviour must have shape \(5, 5\)"):
        sample_transitions(lmdp, np.random.default_rng(0), n_episodes=1, behaviour=sp.eye_array(3))


# --------------------------------------------------------------------------------------------
# z_learning
# --------------------------------------------------------------------------------------------


def test_z_learning_by_hand():
    lmdp = lazy_corridor(2, reward=-0.5, goal_reward=-1.0)  # interior 0, 1; goal 2
    transitions = Transitions(
        states=np.array([1, 1, 0]),
        states_next=np.array([2, 1, 1]),
        importance_weights=np.array([1.0, 2.0, 0.5]),
    )
    result = z_learning(lmdp, transitions, constant=1.0, initial=0.8)
    assert isinstance(result, ZLearningResult)
    m, q = math.exp(-0.5), math.exp(-1.0)
    z1 = 0.0 * 0.8 + 1.0 * m * q  # eta = 1/(1+0) = 1
    z1 = 0.5 * z1 + 0.5 * m * 2.0 * z1  # eta = 1/2, s' = s
    z0 = 0.0 * 0.8 + 1.0 * m * 0.5 * z1  # eta = 1
    np.testing.assert_allclose(result.desirability, [z0, z1, q], rtol=1e-15)
    np.testing.assert_array_equal(result.n_updates, [1, 2, 0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.desirability = None


def test_z_learning_without_samples_keeps_the_initial_values():
    lmdp = lazy_corridor(3, left_exit_reward=-2.0)
    empty = Transitions(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    result = z_learning(lmdp, empty, initial=0.7)
    np.testing.assert_allclose(result.desirability, [math.exp(-2.0), 0.7, 0.7, 0.7, 1.0])
    np.testing.assert_array_equal(result.n_updates, 0)


@pytest.mark.parametrize("sampling", ["passive", "importance"])
def test_multitask_z_learning_equals_per_task_z_learning(sampling):
    """One (n_boundary, k) run equals k single-task runs on the same samples, exactly."""
    lmdp = random_chain(10, np.random.default_rng(11), n_boundary=3, temperature=0.6)
    behaviour = None
    if sampling == "importance":
        policy = optimal_policy(lmdp, solve_desirability(lmdp).log_desirability)
        behaviour = sp.csr_array(0.5 * policy + 0.5 * lmdp.passive_dynamics)
    transitions = sample_transitions(
        lmdp, np.random.default_rng(12), n_episodes=300, behaviour=behaviour
    )
    if sampling == "importance":
        assert np.any(transitions.importance_weights != 1.0)
    Q = np.column_stack([np.eye(3), np.random.default_rng(13).uniform(0, 1, size=(3, 2))])
    multitask = z_learning(lmdp, transitions, boundary_desirability=Q)
    assert multitask.desirability.shape == (10, 5)
    np.testing.assert_array_equal(multitask.desirability[lmdp.boundary_states], Q)
    for j in range(5):
        single = z_learning(lmdp, transitions, boundary_desirability=Q[:, j])
        np.testing.assert_array_equal(multitask.desirability[:, j], single.desirability)
        np.testing.assert_array_equal(multitask.n_updates, single.n_updates)
    np.testing.assert_array_equal(
        multitask.n_updates, np.bincount(transitions.states, minlength=10)
    )


@pytest.fixture(scope="module")
def chain_for_convergence():
    lmdp = lazy_corridor(10, reward=-0.2)  # 10 interior states, goal exit on the right
    solution = solve_desirability(lmdp)
    return lmdp, solution.log_desirability


def test_z_learning_converges_with_passive_sampling(chain_for_convergence):
    """Passive sampling (E5): 3000 episodes, eta = 50 / (50 + n(s))."""
    lmdp, log_z_star = chain_for_convergence
    transitions = sample_transitions(lmdp, np.random.default_rng(0), n_episodes=3000)
    result = z_learning(lmdp, transitions, constant=50.0)
    interior = lmdp.interior_states
    error = np.mean(np.abs(np.log(result.desirability[interior]) - log_z_star[interior]))
    assert error < 0.06, error
    assert result.desirability[lmdp.boundary_states[0]] == 1.0


def test_z_learning_converges_with_importance_sampling(chain_for_convergence):
    """Behaviour u = 0.5 a* + 0.5 P with (E6) weights."""
    lmdp, log_z_star = chain_for_convergence
    policy = optimal_policy(lmdp, log_z_star)
    behaviour = sp.csr_array(0.5 * policy + 0.5 * lmdp.passive_dynamics)
    transitions = sample_transitions(
        lmdp, np.random.default_rng(0), n_episodes=3000, behaviour=behaviour
    )
    assert np.all(transitions.importance_weights > 0) and np.any(transitions.importance_weights < 1)
    result = z_learning(lmdp, transitions, constant=50.0)
    interior = lmdp.interior_states
    error = np.mean(np.abs(np.log(result.desirability[interior]) - log_z_star[interior]))
    assert error < 0.06, error


def test_z_learning_bad_boundary_rows():
    lmdp = lazy_corridor(3, left_exit_reward=-1.0)
    transitions = sample_transitions(lmdp, np.random.default_rng(14), n_episodes=2)
    with pytest.raises(ValueError, match="boundary_desirability needs 2 rows"):
        z_learning(lmdp, transitions, boundary_desirability=np.ones(3))
    with pytest.raises(ValueError, match="boundary_desirability needs 2 rows"):
        z_learning(lmdp, transitions, boundary_desirability=np.ones((1, 2)))


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_z_learning_rejects_a_non_positive_constant():
    lmdp = lazy_corridor(3)
    transitions = sample_transitions(lmdp, np.random.default_rng(15), n_episodes=2)
    with pytest.raises(ValueError, match="constant"):
        z_learning(lmdp, transitions, constant=0.0)


def test_z_learning_rejects_negative_boundary_desirability():
    lmdp = lazy_corridor(3, left_exit_reward=-1.0)
    transitions = sample_transitions(lmdp, np.random.default_rng(16), n_episodes=2)
    with pytest.raises(ValueError, match="boundary_desirability"):
        z_learning(lmdp, transitions, boundary_desirability=np.array([-1.0, 1.0]))
