"""First-exit desirability solves, the optimal controlled dynamics, and power iteration.

Equations (row form, ALGORITHM.md A.2-A.5):

    (E2)  z_I = solve(I - M_I R_II, M_I R_IB z_B)          M_I = diag(exp(r_I / lambda))
    (E3)  a*(s'|s) = p(s'|s) z(s') / G[z](s),   G[z](s) = sum_s'' p(s''|s) z(s'')
    (E4)  z_I <- M_I (R_II z_I + R_IB z_B)                  (power iteration, the reference)

One sparse LU factorisation of ``I - M_I R_II`` serves any number of right-hand sides. Beyond
``ITERATIVE_THRESHOLD`` interior states a Jacobi-preconditioned BiCGSTAB is used instead. Where
desirabilities underflow float64 (long corridors reach 1e-2000), ``solve_desirability`` returns a
finite log-desirability computed by a sweep of windowed solves, each rescaled so that it is exact in
float64 (see ``_log_sweep``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mlmdp_marl.lmdp import LMDP

__all__ = [
    "ITERATIVE_THRESHOLD",
    "ConvergenceWarning",
    "Factorization",
    "LMDPSolution",
    "factorize",
    "optimal_policy",
    "policy_row",
    "power_iteration",
    "sample_next_state",
    "solve_desirability",
]

ITERATIVE_THRESHOLD = 250_000
LOG_TINY = -700.0  # below exp(-700) float64 loses relative accuracy (subnormals from -708)
_ACCEPT_BELOW_SCALE = 450.0  # accepted states lie within exp(-450) of a sweep's scale


class ConvergenceWarning(UserWarning):
    """An iterative solve stopped at ``max_iter`` before reaching its tolerance."""


@dataclass(frozen=True)
class LMDPSolution:
    """The result of a first-exit solve.

    Attributes:
        desirability: z = exp(V / lambda), shape (n_states,) or (n_states, n_tasks). Boundary rows
            hold the boundary desirabilities. May underflow to 0 where ``log_desirability`` is finite.
        log_desirability: log z, same shape; ``-inf`` where z is exactly 0.
        method: "lu", "iterative" or "power".
        n_iter: iterations used (1 for a direct solve).
        converged: False when an iterative method hit ``max_iter``.
    """

    desirability: np.ndarray
    log_desirability: np.ndarray
    method: str
    n_iter: int = 1
    converged: bool = True

    temperature: float = 1.0

    @property
    def cost_to_go(self) -> np.ndarray:
        """v = -lambda log z, the cost-to-go, same shape as ``desirability``."""
        return -self.temperature * self.log_desirability


@dataclass(frozen=True, eq=False)
class Factorization:
    """A reusable factorisation of ``I - M_I R_II`` for one LMDP.

    Build it with :func:`factorize`; pass it to :func:`solve_desirability` to skip refactoring.
    """

    lmdp: LMDP
    method: str
    system: sp.csc_array
    lu: object | None  # scipy SuperLU for method "lu"
    rtol: float = 1e-12
    max_iter: int = 5000

    def solve_interior(self, right_hand_side: np.ndarray) -> tuple[np.ndarray, int, bool]:
        """Solve ``(I - M_I R_II) x = b`` for b of shape (n_interior,) or (n_interior, k)."""
        if right_hand_side.shape[0] == 0:
            return np.zeros_like(right_hand_side), 0, True
        if self.method == "lu":
            return self.lu.solve(np.ascontiguousarray(right_hand_side)), 1, True
        return _iterative_solve(self.system, right_hand_side, self.rtol, self.max_iter)


def factorize(
    lmdp: LMDP, *, method: str = "auto", rtol: float = 1e-12, max_iter: int = 5000
) -> Factorization:
    """Factor the first-exit system of ``lmdp`` once, for many right-hand sides.

    Args:
        lmdp: the problem.
        method: "lu" (sparse LU, symmetric ordering and diagonal pivots, which keeps the M-matrix
            elimination sign-stable), "iterative" (BiCGSTAB, Jacobi-preconditioned) or "auto"
            (LU up to ``ITERATIVE_THRESHOLD`` interior states).
        rtol, max_iter: tolerance and iteration cap of the iterative method.
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    if method not in ("auto", "lu", "iterative"):
        raise ValueError(f"method must be 'auto', 'lu' or 'iterative'; got {method!r}")
    if method == "auto":
        method = "lu" if lmdp.n_interior <= ITERATIVE_THRESHOLD else "iterative"
    m = lmdp.exponentiated_interior_reward
    system = sp.csc_array(
        sp.eye_array(lmdp.n_interior, format="csc") - sp.diags_array(m) @ lmdp.interior_interior
    )
    lu = None
    if method == "lu" and lmdp.n_interior > 0:  # (no interior: nothing to factor)
        lu = spla.splu(
            system,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
    return Factorization(lmdp, method, system, lu, rtol, max_iter)


def _iterative_solve(
    system: sp.csc_array, rhs: np.ndarray, rtol: float, max_iter: int
) -> tuple[np.ndarray, int, bool]:
    diagonal = system.diagonal()
    preconditioner = spla.LinearOperator(system.shape, matvec=lambda x: x / diagonal)
    columns = rhs.reshape(rhs.shape[0], -1)
    out = np.empty_like(columns, dtype=np.float64)
    total, converged = 0, True
    for j in range(columns.shape[1]):
        count = [0]

        def callback(_x, count=count):
            count[0] += 1

        x, info = spla.bicgstab(
            system,
            columns[:, j],
            rtol=rtol,
            atol=0.0,
            maxiter=max_iter,
            M=preconditioner,
            callback=callback,
        )
        out[:, j] = x
        total += count[0]
        if info != 0:
            converged = False
            warnings.warn(
                f"BiCGSTAB stopped after {count[0]} iterations (info={info}) before rtol={rtol}",
                ConvergenceWarning,
                stacklevel=3,
            )
    return out.reshape(rhs.shape), total, converged


def _boundary_values(lmdp: LMDP, boundary_desirability: object | None) -> np.ndarray:
    if boundary_desirability is None:
        return np.array(lmdp.boundary_desirability)
    try:
        values = np.array(boundary_desirability, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(
            f"boundary_desirability must be a numeric array; got "
            f"{type(boundary_desirability).__name__}"
        ) from error
    if values.ndim not in (1, 2) or values.shape[0] != lmdp.n_boundary:
        raise ValueError(
            f"boundary_desirability must have shape ({lmdp.n_boundary},) or "
            f"({lmdp.n_boundary}, n_tasks); got {values.shape}"
        )
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise ValueError("boundary_desirability must be finite and non-negative")
    return values


def solve_desirability(
    lmdp: LMDP,
    boundary_desirability: object | None = None,
    *,
    factorization: Factorization | None = None,
    method: str = "auto",
    log_space: bool | None = None,
) -> LMDPSolution:
    """Solve the linear Bellman equation (E2) of a first-exit LMDP.

    Args:
        lmdp: the problem.
        boundary_desirability: z_B of shape (n_boundary,) or (n_boundary, n_tasks); defaults to
            exp(r_b / lambda) from ``lmdp.state_reward``.
        factorization: a :func:`factorize` result for ``lmdp`` to reuse.
        method: as in :func:`factorize`, when no factorisation is given.
        log_space: compute an exact log-desirability where z underflows (single task only).
            ``None`` (default) does so when the plain solve underflows.

    Returns:
        LMDPSolution with arrays of shape (n_states,) or (n_states, n_tasks).
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    z_boundary = _boundary_values(lmdp, boundary_desirability)
    if factorization is None:
        factorization = factorize(lmdp, method=method)
    elif factorization.lmdp is not lmdp:
        raise ValueError("factorization was built for another LMDP")
    m = lmdp.exponentiated_interior_reward
    rhs = lmdp.interior_boundary @ z_boundary
    rhs = (m[:, None] * rhs) if rhs.ndim == 2 else m * rhs
    z_interior, n_iter, converged = factorization.solve_interior(rhs)
    z_interior = np.maximum(z_interior, 0.0)  # round-off can leave -1e-300 in the iterative path
    shape = (lmdp.n_states,) + z_boundary.shape[1:]
    z = np.zeros(shape)
    z[lmdp.interior_states] = z_interior
    z[lmdp.boundary_states] = z_boundary
    with np.errstate(divide="ignore"):
        log_z = np.log(z)
    if boundary_desirability is None:
        log_boundary = lmdp.state_reward[lmdp.boundary_states] / lmdp.temperature
    else:
        with np.errstate(divide="ignore"):
            log_boundary = np.log(z_boundary)
    underflow = z_boundary.ndim == 1 and (
        _underflows(lmdp, z, z_boundary)
        or bool(np.any(np.isfinite(log_boundary) & (z_boundary == 0)))
    )
    if log_space is None:
        log_space = underflow
    if log_space:
        if z_boundary.ndim != 1:
            raise ValueError("log_space solves take one task (boundary_desirability of 1 dim)")
        log_z = _log_sweep(lmdp, log_boundary)
        z = np.exp(log_z)
    return LMDPSolution(z, log_z, factorization.method, n_iter, converged, lmdp.temperature)


def _underflows(lmdp: LMDP, z: np.ndarray, z_boundary: np.ndarray) -> bool:
    interior = z[lmdp.interior_states]
    if interior.size == 0 or not np.any(z_boundary > 0):
        return False
    positive = interior[interior > 0]
    if positive.size < interior.size:
        return True  # exact zeros where a path exists: a true zero needs every path blocked
    return bool(np.log(positive.min()) - np.log(z_boundary.max()) < -_ACCEPT_BELOW_SCALE)


def _log_sweep(lmdp: LMDP, log_boundary: np.ndarray) -> np.ndarray:
    """Exact log-desirability by a sweep of rescaled solves, for one task.

    Known states K start as the boundary. Each round solves the first-exit problem on the unknown
    states U with K as absorbing states of known desirability (exact by the strong Markov property),
    the known values divided by their largest value next to U. States whose rescaled desirability
    is above exp(-450) are accurate in float64 (the paths through underflowed states carry less
    than exp(-250) of their weight) and join K. Rounds repeat until U is empty.
    """
    n = lmdp.n_states
    log_z = np.full(n, -np.inf)
    log_z[lmdp.boundary_states] = log_boundary
    known = np.zeros(n, dtype=bool)
    known[lmdp.boundary_states] = True
    P = lmdp.passive_dynamics
    scaled_reward = lmdp.state_reward / lmdp.temperature
    while not known.all():
        unknown = np.flatnonzero(~known)
        rows = P[unknown]
        R_uu = sp.csr_array(rows[:, unknown])
        R_uk = sp.csr_array(rows[:, np.flatnonzero(known)])
        known_log = log_z[known]
        touched = np.asarray(R_uk.sum(axis=0)).ravel() > 0
        candidates = known_log[touched & np.isfinite(known_log)]
        if candidates.size == 0:
            break  # nothing desirable reachable from the rest: z = 0 there
        scale = candidates.max()
        m = np.exp(np.clip(scaled_reward[unknown], -700, 700))
        shifted = np.where(touched & np.isfinite(known_log), known_log - scale, -np.inf)
        rhs = m * (R_uk @ np.exp(shifted))
        system = sp.csc_array(sp.eye_array(unknown.size, format="csc") - sp.diags_array(m) @ R_uu)
        lu = spla.splu(
            system,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        z_rel = np.maximum(lu.solve(rhs), 0.0)
        with np.errstate(divide="ignore"):
            log_rel = np.log(z_rel)
        accept = log_rel >= -_ACCEPT_BELOW_SCALE
        if not accept.any():
            accept = log_rel >= log_rel.max() - 1e-9 if np.isfinite(log_rel.max()) else accept
            if not accept.any():
                break
        if accept.all():
            log_z[unknown] = log_rel + scale
            known[unknown] = True
            break
        log_z[unknown[accept]] = log_rel[accept] + scale
        known[unknown[accept]] = True
    return log_z


def power_iteration(
    lmdp: LMDP,
    boundary_desirability: object | None = None,
    *,
    rtol: float = 1e-12,
    max_iter: int = 100_000,
) -> LMDPSolution:
    """Z-iteration (E4) from z_I = 0: the independent reference for :func:`solve_desirability`.

    Iterates ``z_I <- M_I (R_II z_I + R_IB z_B)`` until the largest relative change is below
    ``rtol``; the iterates increase monotonically to the fixed point.
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    z_boundary = _boundary_values(lmdp, boundary_desirability)
    m = lmdp.exponentiated_interior_reward
    A = sp.csr_array(sp.diags_array(m) @ lmdp.interior_interior)
    drive = lmdp.interior_boundary @ z_boundary
    drive = (m[:, None] * drive) if drive.ndim == 2 else m * drive
    z_interior = np.zeros_like(drive)
    converged = False
    n_iter = 0
    for n_iter in range(1, max_iter + 1):
        updated = A @ z_interior + drive
        change = np.abs(updated - z_interior)
        scale = np.maximum(np.abs(updated), 1e-300)
        z_interior = updated
        if np.all(change <= rtol * scale):
            converged = True
            break
    if not converged:
        warnings.warn(
            f"power iteration stopped at max_iter={max_iter} before rtol={rtol}",
            ConvergenceWarning,
            stacklevel=2,
        )
    z = np.zeros((lmdp.n_states,) + z_boundary.shape[1:])
    z[lmdp.interior_states] = z_interior
    z[lmdp.boundary_states] = z_boundary
    with np.errstate(divide="ignore"):
        log_z = np.log(z)
    return LMDPSolution(z, log_z, "power", n_iter, converged, lmdp.temperature)


def _row_max(values: np.ndarray, indptr: np.ndarray) -> np.ndarray:
    """Largest entry of each CSR row segment (``-inf`` for empty rows)."""
    n_rows = indptr.size - 1
    out = np.full(n_rows, -np.inf)
    nonempty = indptr[1:] > indptr[:-1]
    if values.size:
        out[nonempty] = np.maximum.reduceat(values, indptr[:-1][nonempty])
    return out


def optimal_policy(lmdp: LMDP, log_desirability: np.ndarray) -> sp.csr_array:
    """Optimal controlled dynamics (E3) as a row-stochastic CSR array, computed in log space.

    Args:
        lmdp: the problem.
        log_desirability: log z of shape (n_states,), e.g. ``solution.log_desirability``.

    Returns:
        CSR array of shape (n_states, n_states). Row s of an interior state is a*(.|s), with support
        inside that of p(.|s); where no desirable state is reachable (G[z](s) = 0) the row falls back
        to p(.|s). Boundary rows are self-loops (absorbing).
    """
    log_z = np.asarray(log_desirability, dtype=np.float64)
    if log_z.shape != (lmdp.n_states,):
        raise ValueError(f"log_desirability must have shape ({lmdp.n_states},); got {log_z.shape}")
    if np.any(np.isnan(log_z)) or np.any(log_z == np.inf):
        raise ValueError("log_desirability must not hold NaN or +inf")
    P = lmdp.passive_dynamics
    rows = sp.csr_array(P[lmdp.interior_states])
    with np.errstate(divide="ignore"):
        logits = np.log(rows.data) + log_z[rows.indices]
    row_of = np.repeat(np.arange(rows.shape[0]), np.diff(rows.indptr))
    peak = _row_max(logits, rows.indptr)
    dead = ~np.isfinite(peak)
    weights = np.exp(logits - np.where(dead, 0.0, peak)[row_of])
    weights[dead[row_of]] = rows.data[dead[row_of]]
    sums = np.add.reduceat(weights, rows.indptr[:-1]) if weights.size else weights
    weights = weights / sums[row_of]
    n = lmdp.n_states
    full_rows = np.concatenate([lmdp.interior_states[row_of], lmdp.boundary_states])
    full_cols = np.concatenate([rows.indices, lmdp.boundary_states])
    full_data = np.concatenate([weights, np.ones(lmdp.n_boundary)])
    return sp.csr_array((full_data, (full_rows, full_cols)), shape=(n, n))


def policy_row(
    passive_row_states: np.ndarray, passive_row_probs: np.ndarray, log_desirability: np.ndarray
) -> np.ndarray:
    """a*(.|s) over the support of one passive row (E3 in log space), shape (n_support,).

    Args:
        passive_row_states: next states s' with p(s'|s) > 0, shape (k,).
        passive_row_probs: p(s'|s), shape (k,).
        log_desirability: log z over all states (or any array indexable by the states).
    """
    with np.errstate(divide="ignore"):
        logits = np.log(passive_row_probs) + log_desirability[passive_row_states]
    peak = logits.max()
    if not np.isfinite(peak):
        return passive_row_probs / passive_row_probs.sum()
    weights = np.exp(logits - peak)
    return weights / weights.sum()


def sample_next_state(policy: sp.csr_array, state: int, rng: np.random.Generator) -> int:
    """Draw s' ~ policy[state, :] with the caller's generator.

    Args:
        policy: row-stochastic CSR array (e.g. from :func:`optimal_policy`).
        state: current state index.
        rng: the caller's ``np.random.Generator``.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator; got {type(rng).__name__}")
    start, stop = policy.indptr[state], policy.indptr[state + 1]
    if stop == start:
        raise ValueError(f"policy row {state} is empty")
    cumulative = np.cumsum(policy.data[start:stop])
    index = int(np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right"))
    return int(policy.indices[start + min(index, stop - start - 1)])
