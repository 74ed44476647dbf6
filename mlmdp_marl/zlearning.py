"""Z-learning: sample-based desirability estimates (Todorov 2006/2009).

    (E5)  z(s) <- (1 - eta) z(s) + eta exp(r(s)/lambda) z(s')                     s' ~ p(.|s)
    (E6)  z(s) <- (1 - eta) z(s) + eta exp(r(s)/lambda) [p(s'|s)/u(s'|s)] z(s')    s' ~ u(.|s)
    (E7)  Z[s,:] <- (1 - eta) Z[s,:] + eta m(s) ((1 - pi(s)) w Z[s',:] + sum_v p~(v|s) Q[v,:])
    eta = c / (c + n(s)),  n(s) = updates of s so far,  c = 50 by default.

The reward is that of the state being left. Boundary desirabilities are fixed (z_B = q_b). Every
function here is pure: the transitions are sampled by :func:`sample_transitions` with the caller's
generator and then consumed by :func:`z_learning`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mlmdp_marl.lmdp import LMDP

__all__ = [
    "Transitions",
    "ZLearningResult",
    "learning_rate",
    "multitask_z_update",
    "sample_transitions",
    "z_learning",
    "z_update",
]


def learning_rate(n_updates: int | np.ndarray, constant: float = 50.0) -> float | np.ndarray:
    """eta = c / (c + n), a per-state schedule (Todorov's c / (c + t))."""
    if constant <= 0:
        raise ValueError(f"constant must be > 0; got {constant}")
    return constant / (constant + np.asarray(n_updates, dtype=np.float64))


def z_update(
    desirability_state: float,
    desirability_next: float,
    *,
    reward: float,
    learning_rate: float,
    temperature: float = 1.0,
    importance_weight: float = 1.0,
) -> float:
    """One Z-learning step (E5; E6 with ``importance_weight = p(s'|s)/u(s'|s)``)."""
    target = np.exp(reward / temperature) * importance_weight * desirability_next
    return (1.0 - learning_rate) * desirability_state + learning_rate * target


def multitask_z_update(
    basis_row: np.ndarray,
    basis_row_next: np.ndarray,
    *,
    reward: float,
    learning_rate: float,
    temperature: float = 1.0,
    importance_weight: float = 1.0,
    virtual_mass: float = 0.0,
    virtual_target: np.ndarray | None = None,
) -> np.ndarray:
    """One multitask step (E7) on a row of the basis, shape (n_tasks,); returns a new row.

    Args:
        basis_row: Z[s, :].
        basis_row_next: Z[s', :] (or Q_b[s', :] when s' is a boundary state).
        reward: r(s), the reward of the state left.
        learning_rate: eta.
        importance_weight: p_phys(s'|s) / u_phys(s'|s) over physical next states.
        virtual_mass: pi(s), the passive mass of virtual exits (boundary copies, subtask states)
            that are never sampled and are handled in expectation.
        virtual_target: sum_v p~(v|s) Q[v, :], shape (n_tasks,); zeros by default.
    """
    extra = 0.0 if virtual_target is None else np.asarray(virtual_target)
    scale = np.exp(reward / temperature) * importance_weight  # as in z_update, bit for bit
    target = (1.0 - virtual_mass) * scale * np.asarray(basis_row_next) + np.exp(
        reward / temperature
    ) * extra
    return (1.0 - learning_rate) * np.asarray(basis_row) + learning_rate * target


@dataclass(frozen=True)
class Transitions:
    """Sampled transitions: ``states[n] -> states_next[n]`` with weights p/u, shape (n,) each."""

    states: np.ndarray
    states_next: np.ndarray
    importance_weights: np.ndarray


@dataclass(frozen=True)
class ZLearningResult:
    """Estimated desirability, shape (n_states,) or (n_states, n_tasks), and updates per state."""

    desirability: np.ndarray
    n_updates: np.ndarray


def _row_sampler(matrix: sp.csr_array):
    cumulative = np.zeros_like(matrix.data)
    for s in range(matrix.shape[0]):
        a, b = matrix.indptr[s], matrix.indptr[s + 1]
        cumulative[a:b] = np.cumsum(matrix.data[a:b])
    return cumulative


def sample_transitions(
    lmdp: LMDP,
    rng: np.random.Generator,
    *,
    n_episodes: int,
    start_states: np.ndarray | None = None,
    behaviour: sp.csr_array | None = None,
    max_steps: int = 10_000,
) -> Transitions:
    """Run first-exit episodes and return their transitions in order.

    Args:
        lmdp: the problem.
        rng: the caller's generator.
        n_episodes: number of episodes.
        start_states: interior states to start from, drawn uniformly per episode (default: all).
        behaviour: u, a row-stochastic CSR array of shape (n_states, n_states) whose support lies
            inside the passive support; default the passive dynamics (weights 1).
        max_steps: cap on the length of one episode.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator; got {type(rng).__name__}")
    P = lmdp.passive_dynamics
    U = P if behaviour is None else sp.csr_array(behaviour)
    if U.shape != P.shape:
        raise ValueError(f"behaviour must have shape {P.shape}; got {U.shape}")
    starts = lmdp.interior_states if start_states is None else np.asarray(start_states)
    cumulative = _row_sampler(U)
    is_boundary = np.zeros(lmdp.n_states, dtype=bool)
    is_boundary[lmdp.boundary_states] = True
    states, nexts = [], []
    for _ in range(n_episodes):
        s = int(starts[rng.integers(starts.size)])
        for _ in range(max_steps):
            a, b = U.indptr[s], U.indptr[s + 1]
            k = int(np.searchsorted(cumulative[a:b], rng.random() * cumulative[b - 1], "right"))
            s_next = int(U.indices[a + min(k, b - a - 1)])
            states.append(s)
            nexts.append(s_next)
            if is_boundary[s_next]:
                break
            s = s_next
    states = np.asarray(states, dtype=np.int64)
    nexts = np.asarray(nexts, dtype=np.int64)
    if behaviour is None:
        weights = np.ones(states.size)
    else:
        weights = np.asarray(P[states, nexts]).ravel() / np.asarray(U[states, nexts]).ravel()
    return Transitions(states, nexts, weights)


def z_learning(
    lmdp: LMDP,
    transitions: Transitions,
    *,
    boundary_desirability: np.ndarray | None = None,
    constant: float = 50.0,
    initial: float = 1.0,
) -> ZLearningResult:
    """Apply (E6) (or E7 row-wise when the boundary values have a task axis) to ``transitions``.

    Args:
        lmdp: the problem (its rewards and temperature).
        transitions: from :func:`sample_transitions`.
        boundary_desirability: q_b of shape (n_boundary,) or Q_b of shape (n_boundary, n_tasks);
            default exp(r_b / lambda).
        constant: c of the learning-rate schedule.
        initial: starting interior desirability (1 is optimistic when rewards are <= 0).
    """
    q = lmdp.boundary_desirability if boundary_desirability is None else boundary_desirability
    q = np.asarray(q, dtype=np.float64)
    if not np.isfinite(constant) or constant <= 0:
        raise ValueError(f"constant must be finite and > 0; got {constant!r}")
    if np.any(~np.isfinite(q)) or np.any(q < 0):
        raise ValueError("boundary_desirability must be finite and non-negative")
    if q.ndim == 0 or q.shape[0] != lmdp.n_boundary:
        raise ValueError(f"boundary_desirability needs {lmdp.n_boundary} rows; got {q.shape}")
    z = np.full((lmdp.n_states,) + q.shape[1:], float(initial))
    z[lmdp.boundary_states] = q
    counts = np.zeros(lmdp.n_states, dtype=np.int64)
    m = np.exp(lmdp.state_reward / lmdp.temperature)
    for s, s_next, weight in zip(
        transitions.states, transitions.states_next, transitions.importance_weights, strict=True
    ):
        eta = constant / (constant + counts[s])
        z[s] = (1.0 - eta) * z[s] + eta * m[s] * weight * z[s_next]
        counts[s] += 1
    return ZLearningResult(z, counts)
