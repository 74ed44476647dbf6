"""Subtask discovery by non-negative matrix factorisation (Earle et al. 2018).

    (E18)  Z ~ D W,        D >= 0 (n_states, k),   W >= 0 (k, n_tasks)
    (E19)  access = alpha * D / max(D)              (row form of the paper's P_t = alpha D)
    (E20)  D_KL(Z || DW) = sum_ij [ Z_ij log(Z_ij / (DW)_ij) - Z_ij + (DW)_ij ]
    (E21)  W <- W * (D^T (Z / DW)) / (D^T 1),    D <- D * ((Z / DW) W^T) / (1 W^T)

Z is the full basis of a layer (E11): row s, column j = desirability at interior state s of the
task "reach the virtual copy of interior state j" (:func:`full_basis_block`). Column t of D is the
desirability profile of subtask t over the states (the paper's Fig. 3d heatmaps); W holds the
weights that compose every full-basis task from the subtasks.

Two solvers, both minimising (E20) by multiplicative updates: scikit-learn's ``NMF`` (the
default, ``solver="mu"``, ``beta_loss="kullback-leibler"``) and the plain numpy loop (E21), kept
as the cross-check. Both are deterministic given ``seed``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mlmdp_marl._validation import as_nonnegative_array
from mlmdp_marl.lmdp import LMDP
from mlmdp_marl.multitask import solve_full_basis, solve_task_basis
from mlmdp_marl.readonly import read_only

__all__ = [
    "NMFOptions",
    "SubtaskFactors",
    "closed_full_basis_block",
    "discover_subtasks",
    "full_basis_block",
    "initial_factors",
    "kl_divergence",
    "multiplicative_update_nmf",
    "subtask_access",
]

_FLOOR = 1e-300
_SOLVERS = ("sklearn", "numpy")
_INITS = ("columns", "random", "nndsvda")


@dataclass(frozen=True)
class NMFOptions:
    """How to factor a full basis.

    Attributes:
        solver: "sklearn" (``sklearn.decomposition.NMF``, ``solver="mu"``,
            ``beta_loss="kullback-leibler"``) or "numpy" (the E21 loop).
        init: "columns" (seeded farthest-point choice of k columns of Z as the start of D, the
            default), "random" (D, W ~ U(0.1, 1.1) scaled to the mean of Z) or "nndsvda"
            (scikit-learn's deterministic SVD-based start; sklearn only, one run).
            Measured on the 20-room corridor (benchmarks/RESULTS.md): "nndsvda" and
            "random" stop in local optima where one factor spans two distant rooms; "columns"
            finds one factor per room.
        n_restarts: seeded starts (>= 1); the run with the lowest divergence is kept. Ignored for
            "nndsvda".
        max_iter: multiplicative-update iterations per run (>= 1).
        tol: stop a run when the divergence falls by less than ``tol`` times its initial value
            over 10 iterations (sklearn's rule); 0 runs ``max_iter`` iterations.
        seed: seeds every start (children of ``np.random.SeedSequence(seed)``).
    """

    solver: str = "sklearn"
    init: str = "columns"
    n_restarts: int = 3
    max_iter: int = 1000
    tol: float = 1e-6
    seed: int = 0

    def __post_init__(self) -> None:
        if self.solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {_SOLVERS}; got {self.solver!r}")
        if self.init not in _INITS:
            raise ValueError(f"init must be one of {_INITS}; got {self.init!r}")
        if self.solver == "numpy" and self.init == "nndsvda":
            raise ValueError("init 'nndsvda' needs solver 'sklearn'; use 'columns' or 'random'")
        for name in ("n_restarts", "max_iter"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1; got {value!r}")
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol must be finite and >= 0; got {self.tol!r}")


@dataclass(frozen=True, eq=False)
class SubtaskFactors:
    """The factors of a full basis (E18), with D normalised to a peak of 1 (E19).

    Attributes:
        subtask_desirability: D / max(D), shape (n_states, n_subtasks); column t is subtask t.
        task_weights: W * max(D), shape (n_subtasks, n_tasks), so ``D W`` is unchanged.
        divergence: D_KL(Z || DW) (E20) of the kept run.
        n_iter: iterations of the kept run.
        solver: "sklearn" or "numpy".

    Columns are ordered by the desirability-weighted mean state index (leftmost subtask first).
    """

    subtask_desirability: np.ndarray
    task_weights: np.ndarray
    divergence: float
    n_iter: int
    solver: str

    @property
    def n_subtasks(self) -> int:
        return int(self.subtask_desirability.shape[1])


def full_basis_block(lmdp: LMDP, *, boundary_mass: float = 0.05) -> np.ndarray:
    """The n_interior x n_interior block of the full basis (E11) that NMF factors.

    Row s, column j: desirability at interior state s of "reach the copy of interior state j",
    states and tasks both in ``lmdp.interior_states`` order.
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    basis, copy_task = solve_full_basis(lmdp, boundary_mass=boundary_mass)
    return np.array(basis.desirability_basis[lmdp.interior_states][:, copy_task])


def closed_full_basis_block(
    passive_dynamics: object,
    state_reward: object,
    *,
    boundary_mass: float = 0.05,
    temperature: float = 1.0,
) -> np.ndarray:
    """The full basis (E11) of a domain with no real boundary (every state interior).

    Every state s gets a virtual copy entered with mass eps / (1 + eps); the rest of its passive
    row is divided by (1 + eps). Returns the (n_states, n_states) block Z[s, j] = desirability at s
    of "reach the copy of j", as :func:`full_basis_block` does for an LMDP with a boundary.

    Args:
        passive_dynamics: row-stochastic array of shape (n_states, n_states).
        state_reward: r_i of shape (n_states,), finite.
        boundary_mass: eps > 0.
        temperature: lambda > 0.
    """
    P = sp.csr_array(passive_dynamics, dtype=np.float64)
    n = P.shape[0]
    reward = np.asarray(state_reward, dtype=np.float64)
    if reward.shape != (n,):
        raise ValueError(f"state_reward must have shape ({n},); got {reward.shape}")
    eps = float(boundary_mass)
    if not eps > 0:
        raise ValueError(f"boundary_mass must be > 0; got {boundary_mass}")
    body = sp.csr_array(P / (1.0 + eps))
    body.resize((2 * n, 2 * n))
    exits = sp.csr_array(
        (np.full(n, eps / (1.0 + eps)), (np.arange(n), n + np.arange(n))), shape=body.shape
    )
    augmented = LMDP(
        body + exits, np.concatenate([reward, np.zeros(n)]), n + np.arange(n), temperature
    )
    basis = solve_task_basis(augmented)
    return np.array(basis.desirability_basis[:n])


def kl_divergence(
    full_basis: np.ndarray, subtask_desirability: np.ndarray, task_weights: np.ndarray
) -> float:
    """Generalised KL divergence D_KL(Z || DW) (E20); 0 log 0 = 0."""
    Z = np.asarray(full_basis, dtype=np.float64)
    DW = np.maximum(np.asarray(subtask_desirability) @ np.asarray(task_weights), _FLOOR)
    positive = Z > 0
    return float(np.sum(Z[positive] * np.log(Z[positive] / DW[positive])) - Z.sum() + DW.sum())


def _check_basis(full_basis: object, n_subtasks: object) -> tuple[np.ndarray, int]:
    Z = as_nonnegative_array(full_basis, "full_basis")
    if Z.ndim != 2 or min(Z.shape) == 0:
        raise ValueError(f"full_basis must be a non-empty 2-D array; got shape {Z.shape}")
    if not np.any(Z > 0):
        raise ValueError("full_basis must have a positive entry; got all zeros")
    if isinstance(n_subtasks, bool) or not isinstance(n_subtasks, (int, np.integer)):
        raise TypeError(f"n_subtasks must be an integer; got {type(n_subtasks).__name__}")
    k = int(n_subtasks)
    if k <= 0 or k > Z.shape[0]:
        raise ValueError(f"n_subtasks must lie in [1, n_states={Z.shape[0]}]; got {k}")
    return Z, k


def initial_factors(
    full_basis: np.ndarray, n_subtasks: int, init: str, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A start (D0, W0) for multiplicative updates.

    "random": D0, W0 ~ U(0.1, 1.1), scaled so that mean(D0 W0) = mean(Z).
    "columns": D0 = k columns of Z chosen by farthest-point sampling in cosine similarity (the
    first at random, then each time the column least similar to all chosen ones), divided by
    their peak; W0 from 20 W-updates of (E21) with D0 fixed, starting from a constant.
    """
    Z = full_basis
    n, m = Z.shape
    k = n_subtasks
    if init == "random":
        D = rng.uniform(0.1, 1.1, size=(n, k))
        W = rng.uniform(0.1, 1.1, size=(k, m))
        scale = np.sqrt(Z.mean() / max((D @ W).mean(), _FLOOR))
        return D * scale, W * scale
    if init != "columns":
        raise ValueError(f"init must be 'columns' or 'random'; got {init!r}")
    norms = np.linalg.norm(Z, axis=0)
    usable = np.flatnonzero(norms > 0)
    if usable.size < k:
        raise ValueError(
            f"init 'columns' needs n_subtasks <= {usable.size} non-zero columns; got {k}"
        )
    U = Z[:, usable] / norms[usable]
    chosen = [int(rng.integers(usable.size))]
    similarity = U.T @ U[:, chosen[0]]
    similarity[chosen[0]] = np.inf
    for _ in range(k - 1):
        j = int(np.argmin(similarity))
        chosen.append(j)
        similarity = np.maximum(similarity, U.T @ U[:, j])
        similarity[j] = np.inf
    D = np.array(Z[:, usable[chosen]])
    D /= D.max()
    W = np.full((k, m), Z.mean() / max(D.mean() * k, _FLOOR))
    for _ in range(20):
        W *= (D.T @ (Z / np.maximum(D @ W, _FLOOR))) / np.maximum(D.sum(axis=0)[:, None], _FLOOR)
    return D, W


def _mu_run(
    Z: np.ndarray, D: np.ndarray, W: np.ndarray, max_iter: int, tol: float, record_history: bool
) -> tuple[np.ndarray, np.ndarray, float, int, np.ndarray]:
    history = []
    start = kl_divergence(Z, D, W)
    previous = start
    n_iter = 0
    for n_iter in range(1, max_iter + 1):
        ratio = Z / np.maximum(D @ W, _FLOOR)
        W = W * ((D.T @ ratio) / np.maximum(D.sum(axis=0)[:, None], _FLOOR))
        ratio = Z / np.maximum(D @ W, _FLOOR)
        D = D * ((ratio @ W.T) / np.maximum(W.sum(axis=1)[None, :], _FLOOR))
        if record_history:
            history.append(kl_divergence(Z, D, W))
        if tol > 0 and n_iter % 10 == 0:
            current = history[-1] if record_history else kl_divergence(Z, D, W)
            if (previous - current) / max(start, _FLOOR) < tol:
                break
            previous = current
    return D, W, kl_divergence(Z, D, W), n_iter, np.array(history)


def multiplicative_update_nmf(
    full_basis: object,
    n_subtasks: int,
    *,
    seed: int = 0,
    init: str = "random",
    n_restarts: int = 5,
    max_iter: int = 1000,
    tol: float = 0.0,
    record_history: bool = False,
) -> tuple[np.ndarray, np.ndarray, float, int, np.ndarray]:
    """Lee-Seung multiplicative updates for the KL divergence (E21), plain numpy.

    Each restart starts from :func:`initial_factors` with ``np.random.default_rng`` of one child of
    ``np.random.SeedSequence(seed)``; the run with the lowest final divergence is kept.

    Returns:
        (D of shape (n_states, k), W of shape (k, n_tasks), divergence, n_iter, history) where
        history holds the kept run's divergence after every iteration when ``record_history``
        (else it is empty); it is non-increasing (Lee & Seung 2001).
    """
    Z, k = _check_basis(full_basis, n_subtasks)
    best = None
    for child in np.random.SeedSequence(seed).spawn(n_restarts):
        D, W = initial_factors(Z, k, init, np.random.default_rng(child))
        run = _mu_run(Z, D, W, max_iter, tol, record_history)
        if best is None or run[2] < best[2]:
            best = run
    return best


def _sklearn_nmf(Z: np.ndarray, k: int, options: NMFOptions) -> tuple:
    from sklearn.decomposition import NMF
    from sklearn.exceptions import ConvergenceWarning as SklearnConvergenceWarning

    if options.init == "nndsvda":
        if k > min(Z.shape):
            raise ValueError(
                f"n_subtasks must be <= min(full_basis.shape)={min(Z.shape)} for init 'nndsvda'; "
                f"got {k}"
            )
        starts = [None]
    else:
        starts = np.random.SeedSequence(options.seed).spawn(options.n_restarts)
    best = None
    for child in starts:
        model = NMF(
            n_components=k,
            init="nndsvda" if child is None else "custom",
            solver="mu",
            beta_loss="kullback-leibler",
            max_iter=options.max_iter,
            tol=options.tol,
            random_state=options.seed,
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SklearnConvergenceWarning)
            if child is None:
                D = model.fit_transform(Z)
            else:
                D0, W0 = initial_factors(Z, k, options.init, np.random.default_rng(child))
                D = model.fit_transform(Z, W=D0, H=W0)
        W = model.components_
        divergence = kl_divergence(Z, D, W)
        if best is None or divergence < best[2]:
            best = (D, W, divergence, int(model.n_iter_))
    return best


def discover_subtasks(
    full_basis: object, n_subtasks: int, *, options: NMFOptions | None = None
) -> SubtaskFactors:
    """Factor a full basis into ``n_subtasks`` subtasks (E18-E21), KL divergence, seeded.

    Args:
        full_basis: Z of shape (n_states, n_tasks), finite and non-negative (e.g.
            :func:`full_basis_block`).
        n_subtasks: k, in [1, n_states].
        options: solver, initialisation, restarts, iterations and seed (:class:`NMFOptions`).

    Returns:
        SubtaskFactors with D normalised to a peak of 1 (E19) and columns in centroid order.

    Raises:
        ValueError: ``full_basis`` not 2-D, negative or non-finite; ``n_subtasks`` out of range.
    """
    options = options or NMFOptions()
    if not isinstance(options, NMFOptions):
        raise TypeError(f"options must be NMFOptions; got {type(options).__name__}")
    Z, k = _check_basis(full_basis, n_subtasks)
    if options.solver == "sklearn":
        D, W, divergence, n_iter = _sklearn_nmf(Z, k, options)
    else:
        D, W, divergence, n_iter, _ = multiplicative_update_nmf(
            Z,
            k,
            seed=options.seed,
            init=options.init,
            n_restarts=options.n_restarts,
            max_iter=options.max_iter,
            tol=options.tol,
        )
    peak = D.max()
    if not peak > 0:
        raise ValueError("the factorisation returned an all-zero D; try another seed or init")
    D = D / peak
    W = W * peak
    mass = D.sum(axis=0)
    centroid = (np.arange(D.shape[0]) @ D) / np.maximum(mass, _FLOOR)
    order = np.argsort(centroid, kind="stable")
    return SubtaskFactors(
        read_only(np.ascontiguousarray(D[:, order])),
        read_only(np.ascontiguousarray(W[order])),
        float(divergence),
        int(n_iter),
        options.solver,
    )


def subtask_access(subtask_desirability: object, alpha: float = 0.05) -> np.ndarray:
    """Raw subtask access ``alpha * D / max(D)`` (E19), row form.

    Args:
        subtask_desirability: D of shape (n_interior, n_subtasks), non-negative, not all zero
            (a :class:`SubtaskFactors` is accepted too).
        alpha: peak access mass, in (0, 1].

    Returns:
        access_matrix of shape (n_interior, n_subtasks): row s is the unnormalised passive mass
        from interior state s into each subtask state (before the E12 row normalisation).
    """
    if isinstance(subtask_desirability, SubtaskFactors):
        subtask_desirability = subtask_desirability.subtask_desirability
    D = as_nonnegative_array(subtask_desirability, "subtask_desirability")
    if D.ndim != 2 or min(D.shape) == 0:
        raise ValueError(f"subtask_desirability must be a non-empty 2-D array; got {D.shape}")
    alpha = _check_alpha(alpha)
    peak = D.max()
    if not peak > 0:
        raise ValueError("subtask_desirability must have a positive entry; got all zeros")
    return alpha * D / peak


def _check_alpha(alpha: object) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.floating, np.integer)):
        raise TypeError(f"alpha must be a real number; got {type(alpha).__name__}")
    value = float(alpha)
    if not (0.0 < value <= 1.0):
        raise ValueError(f"alpha must lie in (0, 1]; got {value}")
    return value
