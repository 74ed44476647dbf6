"""Multitask LMDPs: task bases, composition and task weights (Saxe et al. 2017).

    (E8)   Z_I = solve(I - M_I R_II, M_I R_IB Q_b)              one solve, n_tasks right-hand sides
    (E9)   z = Z w,   z_B = Q_b w                                composition (exponentiated space)
    (E10)  w = argmin_{w >= 0} || Q_b w - q_b ||_2              (NNLS; exact when Q_b = I)
    (E11)  full basis: every interior state s gets a virtual absorbing copy entered with mass
           eps_b / (1 + eps_b); the other passive mass is divided by (1 + eps_b)

Composition holds for boundary *desirabilities* q_b = exp(r_b / lambda), not for raw rewards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.sparse as sp
from scipy.special import logsumexp

from mlmdp_marl._validation import as_nonnegative_array, as_positive_float
from mlmdp_marl.lmdp import LMDP
from mlmdp_marl.readonly import read_only
from mlmdp_marl.solve import Factorization, factorize, solve_desirability

__all__ = [
    "TaskBasis",
    "TaskWeightFit",
    "compose",
    "compose_log",
    "fit_task_weights",
    "full_basis_lmdp",
    "solve_full_basis",
    "solve_task_basis",
]


@dataclass(frozen=True, eq=False)
class TaskBasis:
    """A desirability basis: one first-exit solve per boundary-reward task.

    Attributes:
        lmdp: the LMDP every task shares (dynamics and interior rewards).
        boundary_desirability_basis: Q_b, shape (n_boundary, n_tasks); column j holds
            exp(r_b^j / lambda) (Saxe's Q_b, called ``boundary_reward_basis`` in some texts).
        desirability_basis: Z, shape (n_states, n_tasks); boundary rows equal Q_b.
        log_desirability_basis: log Z, same shape (``-inf`` where Z is 0).
    """

    lmdp: LMDP
    boundary_desirability_basis: np.ndarray
    desirability_basis: np.ndarray
    log_desirability_basis: np.ndarray

    @property
    def n_tasks(self) -> int:
        return int(self.boundary_desirability_basis.shape[1])

    def __repr__(self) -> str:
        return f"TaskBasis(n_states={self.lmdp.n_states}, n_tasks={self.n_tasks})"


@dataclass(frozen=True)
class TaskWeightFit:
    """Task weights w >= 0 with ``Q_b w ~ q_b`` and the 2-norm residual ``||Q_b w - q_b||``."""

    task_weights: np.ndarray
    residual: float


def solve_task_basis(
    lmdp: LMDP,
    boundary_desirability_basis: object | None = None,
    *,
    factorization: Factorization | None = None,
) -> TaskBasis:
    """Solve (E8) for every column of Q_b with one factorisation.

    Args:
        lmdp: the shared LMDP.
        boundary_desirability_basis: Q_b of shape (n_boundary, n_tasks), finite and non-negative;
            default the identity (task j = "exit at boundary state j": reward 0 there, -inf
            elsewhere).
        factorization: reuse a :func:`factorize` result.

    Returns:
        TaskBasis with Z of shape (n_states, n_tasks).
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    if boundary_desirability_basis is None:
        Q = np.eye(lmdp.n_boundary)
    else:
        Q = as_nonnegative_array(boundary_desirability_basis, "boundary_desirability_basis")
        if Q.ndim != 2 or Q.shape[0] != lmdp.n_boundary or Q.shape[1] == 0:
            raise ValueError(
                f"boundary_desirability_basis must have shape ({lmdp.n_boundary}, n_tasks) with "
                f"n_tasks >= 1; got {Q.shape}"
            )
    solution = solve_desirability(lmdp, Q, factorization=factorization or factorize(lmdp))
    return TaskBasis(
        lmdp,
        read_only(Q),
        read_only(solution.desirability),
        read_only(solution.log_desirability),
    )


def compose(basis: TaskBasis, task_weights: object) -> np.ndarray:
    """z = Z w (E9) over all states, shape (n_states,).

    Args:
        basis: the task basis.
        task_weights: w of shape (n_tasks,), finite and non-negative.
    """
    w = as_nonnegative_array(task_weights, "task_weights", shape=(basis.n_tasks,))
    return basis.desirability_basis @ w


def compose_log(basis: TaskBasis, log_task_weights: object) -> np.ndarray:
    """log z = logsumexp_j(log Z[:, j] + log w_j), shape (n_states,): (E9) without overflow.

    Args:
        basis: the task basis.
        log_task_weights: log w of shape (n_tasks,); ``-inf`` entries drop a task.
    """
    log_w = np.asarray(log_task_weights, dtype=np.float64)
    if log_w.shape != (basis.n_tasks,):
        raise ValueError(f"log_task_weights must have shape ({basis.n_tasks},); got {log_w.shape}")
    if np.any(np.isnan(log_w)) or np.any(log_w == np.inf):
        raise ValueError("log_task_weights must not hold NaN or +inf")
    return logsumexp(basis.log_desirability_basis + log_w[None, :], axis=1)


def fit_task_weights(basis: TaskBasis, boundary_desirability: object) -> TaskWeightFit:
    """Non-negative weights reproducing a new task's boundary desirability (E10).

    Args:
        basis: the task basis with Q_b of shape (n_boundary, n_tasks).
        boundary_desirability: q_b of shape (n_boundary,), finite and non-negative.

    Returns:
        TaskWeightFit(task_weights, residual); exact (residual 0) when Q_b is the identity.
    """
    Q = basis.boundary_desirability_basis
    q = as_nonnegative_array(boundary_desirability, "boundary_desirability", shape=(Q.shape[0],))
    if Q.shape[0] == Q.shape[1] and np.array_equal(Q, np.eye(Q.shape[0])):
        return TaskWeightFit(q, 0.0)
    weights, residual = scipy.optimize.nnls(Q, q)
    return TaskWeightFit(weights, float(residual))


def full_basis_lmdp(lmdp: LMDP, *, boundary_mass: float = 0.05) -> tuple[LMDP, np.ndarray]:
    """The LMDP of the full basis (E11): one virtual absorbing copy per interior state.

    States of the new LMDP: the original states, then copy c(s) = n_states + k for the k-th interior
    state s. Interior rows become ``p(.|s) / (1 + eps)`` plus ``eps / (1 + eps)`` into c(s). The
    original boundary states keep their rewards; copies have reward 0 (desirability 1).

    Returns:
        (augmented LMDP, copy_states) with copy_states of shape (n_interior,), in interior order.
    """
    eps = as_positive_float(boundary_mass, "boundary_mass")
    n, n_i = lmdp.n_states, lmdp.n_interior
    P = lmdp.passive_dynamics
    scale = np.ones(n)
    scale[lmdp.interior_states] = 1.0 / (1.0 + eps)
    copies = n + np.arange(n_i)
    body = sp.csr_array(sp.diags_array(scale) @ P)
    body.resize((n + n_i, n + n_i))
    exits = sp.csr_array(
        (np.full(n_i, eps / (1.0 + eps)), (lmdp.interior_states, copies)), shape=body.shape
    )
    reward = np.concatenate([lmdp.state_reward, np.zeros(n_i)])
    boundary = np.concatenate([lmdp.boundary_states, copies])
    return LMDP(body + exits, reward, boundary, lmdp.temperature), copies


def solve_full_basis(lmdp: LMDP, *, boundary_mass: float = 0.05) -> tuple[TaskBasis, np.ndarray]:
    """Full basis (E11): one task per interior state ("reach the copy of s").

    Returns:
        (basis, copy_task_index). ``basis.lmdp`` is the augmented LMDP from :func:`full_basis_lmdp`;
        its tasks are its boundary states in order (original boundary, then copies);
        ``copy_task_index[k]`` is the task of the k-th interior state's copy.
        ``basis.desirability_basis[lmdp.interior_states][:, copy_task_index]`` is the N_i x N_i
        block that NMF factors.
    """
    augmented, copies = full_basis_lmdp(lmdp, boundary_mass=boundary_mass)
    basis = solve_task_basis(augmented)
    copy_task_index = np.searchsorted(augmented.boundary_states, copies)
    return basis, read_only(copy_task_index)
