"""First-exit desirability solves, the optimal controlled dynamics, and power iteration.

Equations (row form; Todorov 2006, Saxe et al. 2017):

    (E2)  z_I = solve(I - M_I R_II, M_I R_IB z_B)          M_I = diag(exp(r_I / lambda))
    (E3)  a*(s'|s) = p(s'|s) z(s') / G[z](s),   G[z](s) = sum_s'' p(s''|s) z(s'')
    (E4)  z_I <- M_I (R_II z_I + R_IB z_B)                  (power iteration, the reference)

One sparse LU factorisation of ``I - M_I R_II`` serves any number of right-hand sides. Beyond
``ITERATIVE_THRESHOLD`` interior states ``factorize`` falls back to Jacobi-preconditioned BiCGSTAB,
which is only normwise accurate (z far below max z can be wrong by any factor). Where desirabilities
underflow float64 (long corridors reach 1e-2000), ``solve_desirability`` returns a finite, exact
log-desirability computed by a sweep of windowed solves, each rescaled so that it is exact in
float64 (see ``_log_sweep``); a single-task "auto" solve beyond the threshold goes straight to it.
Where the passive dynamics are reversible among interior states (any grid or graph walk uniform
over each state's moves), the sweep's windows are factorised as symmetric LDL^T (``qdldl``; see
``mlmdp_marl.detailed_balance``), about three times cheaper than SuperLU's LU of the same window.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse import csgraph

from mlmdp_marl.detailed_balance import SymmetricFactor, detailed_balance_log_weights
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
LOG_UNDERFLOW = -745.0  # exp(x) is 0 in float64 below this
SWEEP_INITIAL_RADIUS = 64  # hops of the first window of the log sweep
SWEEP_BAND = 30.0  # nats of decay a sweep round aims to accept
SWEEP_MARGIN = 30.0  # accepted z lie exp(30) above the per-state truncation bound (< 1e-13)
_SWEEP_MIN_WINDOW = 4096  # smaller windows grow towards a 450-nat band
SWEEP_SPLIT_ABOVE = 40_000  # larger windows are solved as two overlapping parts (two threads)
SWEEP_OVERLAP = 0.25  # each part reaches overlap * radius seed hops into the other one


class ConvergenceWarning(UserWarning):
    """An iterative solve stopped at ``max_iter`` before reaching its tolerance."""


@dataclass(frozen=True)
class LMDPSolution:
    """The result of a first-exit solve.

    Attributes:
        desirability: z = exp(V / lambda), shape (n_states,) or (n_states, n_tasks). Boundary
            rows hold the boundary desirabilities. May underflow to 0 where ``log_desirability``
            is finite.
        log_desirability: log z, same shape; ``-inf`` where z is exactly 0.
        method: "lu", "iterative", "sweep" (the log-space sweep of ``_log_sweep``) or "power".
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
            elimination sign-stable), "iterative" (BiCGSTAB, Jacobi-preconditioned; its tolerance
            is normwise, so it is accurate only near max z) or "auto" (LU up to
            ``ITERATIVE_THRESHOLD`` interior states).
        rtol: relative tolerance of the iterative method.
        max_iter: iteration cap of the iterative method.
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
    threads: int | None = None,
) -> LMDPSolution:
    """Solve the linear Bellman equation (E2) of a first-exit LMDP.

    Args:
        lmdp: the problem.
        boundary_desirability: z_B of shape (n_boundary,) or (n_boundary, n_tasks); defaults to
            exp(r_b / lambda) from ``lmdp.state_reward``.
        factorization: a :func:`factorize` result for ``lmdp`` to reuse.
        method: as in :func:`factorize`, when no factorisation is given. "iterative" (BiCGSTAB) is
            only normwise accurate: desirabilities far below max z can be off by any factor, or 0.
        log_space: compute an exact log-desirability where z underflows (single task only), by the
            windowed sweep of :func:`_log_sweep`. ``None`` (default) does so when the plain solve
            underflows; a single-task "auto" solve above ``ITERATIVE_THRESHOLD`` interior states
            goes straight to the sweep (exact, where BiCGSTAB would only be normwise accurate).
            ``True`` skips the plain solve unless an LU ``factorization`` is given (its solve is
            then the sweep's first round). ``False``: the plain solve only.
        threads: worker threads of the sweep, which solves the two parts of each large window
            concurrently (SuperLU releases the GIL); default ``min(2, os.cpu_count())``. The
            result is bit-identical for any thread count.

    Returns:
        LMDPSolution with arrays of shape (n_states,) or (n_states, n_tasks). ``method`` is
        "sweep" when the values come from the log-space sweep.
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    if method not in ("auto", "lu", "iterative"):
        raise ValueError(f"method must be 'auto', 'lu' or 'iterative'; got {method!r}")
    z_boundary = _boundary_values(lmdp, boundary_desirability)
    if log_space and z_boundary.ndim != 1:
        raise ValueError("log_space solves take one task (boundary_desirability of 1 dim)")
    if factorization is not None and factorization.lmdp is not lmdp:
        raise ValueError("factorization was built for another LMDP")
    if boundary_desirability is None:
        log_boundary = lmdp.state_reward[lmdp.boundary_states] / lmdp.temperature
    else:
        with np.errstate(divide="ignore"):
            log_boundary = np.log(z_boundary)
    straight_to_sweep = factorization is None and (
        bool(log_space)
        or (
            log_space is None
            and z_boundary.ndim == 1
            and method == "auto"
            and lmdp.n_interior > ITERATIVE_THRESHOLD
        )
    )
    if straight_to_sweep:
        log_z = _log_sweep(lmdp, log_boundary, threads=threads)
        return LMDPSolution(np.exp(log_z), log_z, "sweep", 1, True, lmdp.temperature)
    if factorization is None:
        factorization = factorize(lmdp, method=method)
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
    if log_space is None:
        log_space = z_boundary.ndim == 1 and (
            _underflows(lmdp, z, z_boundary)
            or bool(np.any(np.isfinite(log_boundary) & (z_boundary == 0)))
        )
    if not log_space:
        return LMDPSolution(z, log_z, factorization.method, n_iter, converged, lmdp.temperature)
    # An LU solve is componentwise exact wherever it did not underflow (M-matrix LU with diagonal
    # pivots: no cancellation), so it serves as the sweep's first round.
    first_round = log_z if factorization.method == "lu" else None
    log_z = _log_sweep(lmdp, log_boundary, first_round=first_round, threads=threads)
    return LMDPSolution(np.exp(log_z), log_z, "sweep", n_iter, converged, lmdp.temperature)


def _underflows(lmdp: LMDP, z: np.ndarray, z_boundary: np.ndarray) -> bool:
    interior = z[lmdp.interior_states]
    if interior.size == 0 or not np.any(z_boundary > 0):
        return False
    positive = interior[interior > 0]
    if positive.size < interior.size:
        return True  # exact zeros where a path exists: a true zero needs every path blocked
    return bool(np.log(positive.min()) - np.log(z_boundary.max()) < -_ACCEPT_BELOW_SCALE)


def _entry_positions(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions in CSR ``data``/``indices`` of the entries of ``rows``, and each one's row slot."""
    starts = indptr[rows]
    counts = indptr[rows + 1] - starts
    slot = np.repeat(np.arange(rows.size), counts)
    offsets = np.cumsum(counts) - counts
    return np.repeat(starts - offsets, counts) + np.arange(slot.size), slot


@dataclass
class _SweepGraph:
    """What the sweep needs from ``P``, built once: interior rows and the reverse hop graph.

    ``reverse[j, i] = 1`` for each step i -> j of an interior state i (z_i depends on z_j);
    ``reverse_position[e]`` is where entry e of ``rows`` (the CSR of P with boundary rows emptied;
    ``LMDP`` keeps P canonical: sorted, no duplicates, no explicit zeros) sits in
    ``reverse.data``, so that edges into a known state can be closed.
    """

    rows: sp.csr_array
    reverse: sp.csr_array
    reverse_position: np.ndarray
    unknown_predecessors: np.ndarray  # per state: how many unknown states step into it

    @classmethod
    def build(cls, lmdp: LMDP) -> _SweepGraph:
        P = lmdp.passive_dynamics
        n = lmdp.n_states
        counts = np.diff(P.indptr)
        counts[lmdp.boundary_states] = 0
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        keep, _ = _entry_positions(P.indptr.astype(np.int64), lmdp.interior_states)
        rows = sp.csr_array((P.data[keep], P.indices[keep], indptr), shape=(n, n))
        # CSC of ``rows`` = CSR of its transpose; an entry index in the data gives the positions.
        numbered = sp.csr_array(
            (np.arange(1, keep.size + 1, dtype=np.float64), rows.indices, rows.indptr),
            shape=(n, n),
        ).tocsc()
        position = np.empty(keep.size, dtype=np.int64)
        position[numbered.data.astype(np.int64) - 1] = np.arange(keep.size)
        index_type = np.int32 if max(n, keep.size) < 2**31 else np.int64  # csgraph's own type
        reverse = sp.csr_array(
            (
                np.ones(keep.size),
                numbered.indices.astype(index_type),
                numbered.indptr.astype(index_type),
            ),
            shape=(n, n),
        )
        return cls(rows, reverse, position, np.diff(numbered.indptr).astype(np.int64))

    def close(self, states: np.ndarray) -> None:
        """Mark ``states`` known: no hop path may pass through them, predecessors updated."""
        positions, _ = _entry_positions(self.rows.indptr, states)
        self.reverse.data[self.reverse_position[positions]] = np.inf
        np.subtract.at(self.unknown_predecessors, self.rows.indices[positions], 1)


def _default_threads() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def _log_sweep(
    lmdp: LMDP,
    log_boundary: np.ndarray,
    *,
    first_round: np.ndarray | None = None,
    initial_radius: int = SWEEP_INITIAL_RADIUS,
    band: float = SWEEP_BAND,
    margin: float = SWEEP_MARGIN,
    split_above: int | None = SWEEP_SPLIT_ABOVE,
    overlap: float = SWEEP_OVERLAP,
    threads: int | None = None,
    record: list | None = None,
) -> np.ndarray:
    """Exact log-desirability by a sweep of rescaled, windowed solves, for one task.

    Known states K start as the boundary (``log_boundary`` holds log z_B, so exits below
    exp(-745) keep their value). Each round takes the frontier of K (known states that an unknown
    state steps into), divides its desirabilities by their largest value exp(scale), and solves the
    first-exit problem on the window W: the unknown states within ``radius`` hops of the frontier
    (breadth-first over the reverse graph, through unknown states only). K is absorbing with its
    known values (exact by the strong Markov property) and the unknown states beyond W are
    absorbing with z = 0. The truncation lowers z in W by at most the largest z beyond W, which is
    estimated from W's outer layer: ``z(j) <= z(i) / (m_i p(j|i))`` for each step i -> j leaving
    W. Per state, the loss is at most ``exp(outer) h(i)``, where ``h = (I - M R_WW)^-1 M R_WU 1``
    (the discounted chance of leaving W to an unknown state) comes from a second right-hand side
    of the same LU. States whose rescaled z is at least ``exp(margin)`` above that bound, and at
    least exp(-450) (so that float64 is exact there: the LU of the M-matrix does not cancel, and
    paths through states that underflow in W carry less than exp(-250) of their weight), join K.
    Since h also decays towards the outer layer, about the last ``margin / 2`` nats of a window
    stay unknown (a global bound would leave ``margin``).

    The radius adapts so that a window spans about ``band + margin / 2`` nats of decay beyond the
    frontier: windows are thin bands, and on a grid each LU has quasi-1-D fill. A window whose
    outer layer is too close to the scale to accept a band of ``band / 2`` nats is detected a
    posteriori; the radius is doubled and the round redone. Windows that hold fewer than
    ``_SWEEP_MIN_WINDOW`` states grow towards a 450-nat band (fewer, still cheap, rounds). Hop
    distances are graph distances, so long-range edges are handled as any other step.

    Split windows (two cores): a window of more than ``split_above`` states is cut into two
    overlapping parts, solved independently (each LU in its own thread: SuperLU releases the
    GIL). The frontier seeds are ordered along the frontier by hop distance in the graph of seeds
    whose nearest-seed regions touch, from a peripheral seed; each window state belongs to its
    nearest seed, the two cores split the window in half, and each part extends ``overlap *
    radius`` seed hops into the other core. A part treats every unknown state outside it as
    absorbing with z = 0; the loss from the states of the other part is bounded per state by a
    second solve with the same LU, ``h = (I - M R_AA)^-1 M R_AX zhat_X``, where ``zhat(j) =
    exp(max log m * hops(j))`` bounds z(j) / exp(scale) (a path to the frontier takes at least
    hops(j) steps; valid when no interior reward is positive, otherwise windows are not split). A
    state is accepted from its core's part (else from the other part) where its z is at least
    ``exp(margin)`` above the outer estimate plus h; states near the cut that fail simply stay
    unknown and fall into the next round's window. The parts, their order, the arithmetic and the
    acceptance do not depend on ``threads``, so the result is bit-identical for any thread count.
    A split round that accepts nothing is redone unsplit.

    Reversible dynamics (:func:`~mlmdp_marl.detailed_balance.detailed_balance_log_weights`,
    checked once per call; only when no interior reward is positive): each window's system is
    row-scaled to a symmetric positive definite M-matrix and factorised as LDL^T; a window whose
    scaling would span more than exp(250), or whose solution is not non-negative, falls back to
    the LU.

    ``first_round``: the log-desirability of an unscaled LU solve over all states (no truncation);
    it replaces the first round when its acceptance level lies above exp(-700).
    ``split_above``: ``None`` never splits. ``threads``: worker threads for the part solves
    (default ``min(2, os.cpu_count())``; 1 solves the parts one after the other).
    ``record``: if a list, one dict per round (radius, window, accepted, outer estimate, parts,
    redone).
    """
    n = lmdp.n_states
    log_z = np.full(n, -np.inf)
    log_z[lmdp.boundary_states] = log_boundary
    known = np.zeros(n, dtype=bool)
    known[lmdp.boundary_states] = True
    if known.all():
        return log_z
    threads = _default_threads() if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1; got {threads}")
    graph = _SweepGraph.build(lmdp)
    indptr, indices, probs = graph.rows.indptr, graph.rows.indices, graph.rows.data
    scaled_reward = lmdp.state_reward / lmdp.temperature
    log_m = np.clip(scaled_reward, -700.0, 700.0)
    log_m_max = float(log_m[lmdp.interior_states].max())
    can_split = split_above is not None and log_m_max <= 0.0
    # reversible passive dynamics: each window's system is symmetric after a row scaling (LDL^T)
    log_balance = detailed_balance_log_weights(lmdp) if log_m_max <= 0.0 else None
    scratch = [np.full(n, -1, dtype=np.int64) for _ in range(2 if can_split else 1)]
    frontier = lmdp.boundary_states[graph.unknown_predecessors[lmdp.boundary_states] > 0]
    radius = max(int(initial_radius), 1)
    n_unknown = n - int(known.sum())
    unsplit_redo = False
    pool = ThreadPoolExecutor(max_workers=threads) if can_split and threads > 1 else None
    try:
        while n_unknown:
            frontier_log = log_z[frontier]
            finite = np.isfinite(frontier_log)
            if not finite.any():
                break  # nothing desirable reachable from the rest: z = 0 there
            scale = float(frontier_log[finite].max())
            parts = None
            if first_round is not None and scale - _ACCEPT_BELOW_SCALE >= LOG_TINY:
                window = np.flatnonzero(~known)
                log_rel = first_round[window] - scale
                outer = -np.inf
                certified = np.ones(window.size, dtype=bool)
                first_round = None
            else:
                first_round = None
                seeds = frontier[frontier_log >= scale + LOG_UNDERFLOW]
                limit = np.inf if radius >= n else float(radius)
                split = can_split and limit < np.inf and not unsplit_redo
                found = csgraph.dijkstra(
                    graph.reverse,
                    directed=True,
                    indices=seeds,
                    limit=limit,
                    min_only=True,
                    return_predecessors=split,
                )
                distance = found[0] if split else found
                window = np.flatnonzero(np.isfinite(distance) & ~known)
                if split and window.size > split_above:
                    parts = _split_window(
                        window, seeds, found[2], indptr, indices, scratch[0], overlap * radius
                    )
                if parts is None:
                    log_rel, outer, log_leak, _ = _window_round(
                        window, indptr, indices, probs, known, scratch[0], log_z, log_m, scale,
                        log_balance=log_balance,
                    )  # fmt: skip
                    if limit == np.inf:
                        # Unbounded: the states left out reach the known set only through frontier
                        # states below exp(scale - 745), which the right-hand side drops as 0.
                        outer = -np.inf
                    certified = log_rel >= outer + log_leak + margin
                else:
                    log_rel, outer, certified = _split_round(
                        window, parts, pool, indptr, indices, probs, known, scratch, log_z,
                        log_m, scale, distance, log_m_max, margin, log_balance,
                    )  # fmt: skip
            accept = certified & (log_rel >= -_ACCEPT_BELOW_SCALE)
            n_parts = 1 if parts is None else len(parts)
            solved = window.size if parts is None else sum(where.size for where, _ in parts)
            # per-state bounds certify about margin / 2 nats short of the outer layer
            band_reached = -(outer + margin / 2)
            if np.isfinite(outer) and band_reached < band / 2 and window.size < n_unknown:
                if record is not None:
                    record.append(
                        _round_record(
                            radius, window, accept, outer, scale, n_parts, solved, redone=True
                        )
                    )
                radius *= 2  # window too small to certify a useful band: enlarge, redo
                continue
            if not accept.any():
                if parts is not None:
                    unsplit_redo = True  # the cut left nothing certified: redo in one piece
                    continue
                if np.isfinite(outer):
                    radius *= 2
                    continue
                peak = log_rel.max()
                if not np.isfinite(peak):
                    break
                accept = log_rel >= peak - 1e-9  # the best-connected states, exact (no truncation)
            unsplit_redo = False
            if record is not None:
                record.append(
                    _round_record(
                        radius, window, accept, outer, scale, n_parts, solved, redone=False
                    )
                )
            accepted = window[accept]
            log_z[accepted] = log_rel[accept] + scale
            known[accepted] = True
            n_unknown -= accepted.size
            graph.close(accepted)
            candidates = np.concatenate([frontier, accepted])
            frontier = candidates[graph.unknown_predecessors[candidates] > 0]
            radius = _next_radius(radius, outer, band, margin, window.size)
    finally:
        if pool is not None:
            pool.shutdown()
    return log_z


def _split_window(
    window: np.ndarray,
    seeds: np.ndarray,
    sources: np.ndarray,
    indptr: np.ndarray,
    indices: np.ndarray,
    local: np.ndarray,
    overlap: float,
) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """Two overlapping parts of ``window`` (window positions) and their cores, or ``None``.

    ``sources[s]`` is the nearest seed of state s. Seeds whose regions touch (a step between
    their window states) are neighbours; a seed's position is its hop distance in that graph from
    a peripheral seed (double sweep). The cores split the window states in two halves by the
    position of their seed; each part adds the states within ``overlap`` positions of the cut.
    ``None`` when the seed graph is not connected or a core would be empty.
    """
    size = window.size
    # number the seeds that are nearest to some window state (others own no region)
    owners, seed_of = np.unique(sources[window], return_inverse=True)
    n_seeds = owners.size
    if n_seeds < 2:
        return None
    local[window] = np.arange(size)
    positions, slot = _entry_positions(indptr, window)
    target_local = local[indices[positions]]
    local[window] = -1
    inside = target_local >= 0
    a = seed_of[slot[inside]]
    b = seed_of[target_local[inside]]
    differ = a != b
    touching = sp.csr_array(
        (np.ones(int(differ.sum())), (a[differ], b[differ])), shape=(n_seeds, n_seeds)
    )
    hops = csgraph.dijkstra(touching, directed=False, unweighted=True, indices=0)
    if not np.all(np.isfinite(hops)):
        return None
    start = int(np.argmax(hops))
    position = csgraph.dijkstra(touching, directed=False, unweighted=True, indices=start)
    state_position = position[seed_of]
    cut = np.partition(state_position, size // 2)[size // 2]
    core_a = state_position < cut
    if not core_a.any() or core_a.all():
        return None
    part_a = np.flatnonzero(state_position < cut + overlap)
    part_b = np.flatnonzero(state_position >= cut - overlap)
    return [(part_a, core_a[part_a]), (part_b, ~core_a[part_b])]


def _split_round(
    window, parts, pool, indptr, indices, probs, known, scratch, log_z, log_m, scale,
    distance, log_m_max, margin, log_balance,
):  # fmt: skip
    """Solve the parts of a split window; log_rel over the window, outer estimate, certified."""
    in_window = np.zeros(known.size, dtype=bool)
    in_window[window] = True

    def solve(k: int):
        part = window[parts[k][0]]
        return _window_round(
            part, indptr, indices, probs, known, scratch[k], log_z, log_m, scale,
            in_window=in_window, distance=distance, log_m_max=log_m_max, log_balance=log_balance,
        )  # fmt: skip

    results = list(pool.map(solve, range(len(parts)))) if pool else [solve(0), solve(1)]
    outer = max(result[1] for result in results)
    log_rel = np.full(window.size, -np.inf)
    certified = np.zeros(window.size, dtype=bool)
    for own_core in (True, False):  # a state's core part first, then the other part
        for (where, core), (part_log_rel, _, log_leak, log_cut) in zip(parts, results, strict=True):
            ok = part_log_rel >= np.logaddexp(outer + log_leak, log_cut) + margin
            take = (core == own_core) & ~certified[where] & (ok | own_core)
            log_rel[where[take]] = part_log_rel[take]
            certified[where[take & ok]] = True
    return log_rel, outer, certified


def _window_round(
    window: np.ndarray,
    indptr: np.ndarray,
    indices: np.ndarray,
    probs: np.ndarray,
    known: np.ndarray,
    local: np.ndarray,
    log_z: np.ndarray,
    log_m: np.ndarray,
    scale: float,
    *,
    in_window: np.ndarray | None = None,
    distance: np.ndarray | None = None,
    log_m_max: float = 0.0,
    log_balance: np.ndarray | None = None,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray | None]:
    """One rescaled solve on ``window``: log(z / exp(scale)) there, and the outer-layer estimate.

    The estimate is the largest ``log z(i) - log(m_i p(j|i))`` over steps i -> j leaving the
    window to unknown states (``-inf`` when there are none), relative to the scale. For a part of
    a split window (``in_window`` marks the whole window), steps to the rest of the window are
    left out of the estimate; instead the third value is log h, the bound of what they carry
    (``zhat(j) = exp(log_m_max * distance[j])``, see :func:`_log_sweep`); otherwise ``None``.
    """
    size = window.size
    local[window] = np.arange(size)
    positions, slot = _entry_positions(indptr, window)
    target = indices[positions]
    p = probs[positions]
    target_local = local[target]
    local[window] = -1
    inside = target_local >= 0
    to_known = known[target]
    beyond = ~inside & ~to_known
    if in_window is not None:
        to_cut = beyond & in_window[target]
        beyond &= ~to_cut
    m = np.exp(log_m[window])
    drive = np.exp(log_z[target[to_known]] - scale) * p[to_known]
    rhs = m * np.bincount(slot[to_known], weights=drive, minlength=size)
    columns = [rhs, m * np.bincount(slot[beyond], weights=p[beyond], minlength=size)]
    if in_window is not None:
        bound = np.exp(np.maximum(log_m_max * distance[target[to_cut]], LOG_UNDERFLOW)) * p[to_cut]
        columns.append(m * np.bincount(slot[to_cut], weights=bound, minlength=size))
    right_hand_sides = np.column_stack(columns)
    solution = None
    if log_balance is not None:
        factor = SymmetricFactor.build(
            slot[inside], target_local[inside], p[inside], log_balance[window], log_m[window]
        )
        if factor is not None:
            solution = factor.solve(right_hand_sides)
            del factor
            if not np.all(solution >= 0.0):  # not positive definite after all (or NaN): use LU
                solution = None
    if solution is None:
        system = sp.csc_array(
            (
                np.concatenate([np.ones(size), -m[slot[inside]] * p[inside]]),
                (
                    np.concatenate([np.arange(size), slot[inside]]),
                    np.concatenate([np.arange(size), target_local[inside]]),
                ),
            ),
            shape=(size, size),
        )
        lu = spla.splu(
            system,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        solution = lu.solve(right_hand_sides)
        del lu
    with np.errstate(divide="ignore"):
        logs = np.log(np.maximum(solution, 0.0))
    log_rel, log_leak = logs[:, 0], logs[:, 1]
    log_cut = logs[:, 2] if in_window is not None else None
    with np.errstate(divide="ignore"):
        if beyond.any():
            edge_slot = slot[beyond]
            outer = float(np.max(log_rel[edge_slot] - log_m[window[edge_slot]] - np.log(p[beyond])))
        else:
            outer = -np.inf
    return log_rel, outer, log_leak, log_cut


def _next_radius(radius: int, outer: float, band: float, margin: float, window_size: int) -> int:
    """Hop radius for the next round from the decay seen at the outer layer of this one."""
    if not np.isfinite(outer) or outer >= 0:
        return radius
    per_hop = -outer / radius
    target = (band + margin / 2) / per_hop
    if window_size < _SWEEP_MIN_WINDOW:
        target = max(target, min(2 * radius, (_ACCEPT_BELOW_SCALE + margin) / per_hop))
    return int(np.clip(np.ceil(target), max(radius // 2, 1), 4 * radius))


def _round_record(radius, window, accept, outer, scale, parts, solved, *, redone: bool) -> dict:
    return {
        "radius": radius,
        "window": int(window.size),
        "accepted": int(np.count_nonzero(accept)),
        "outer": outer,
        "scale": scale,
        "parts": parts,
        "solved": int(solved),
        "redone": redone,
    }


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
    while n_iter < max_iter:
        n_iter += 1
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
        CSR array of shape (n_states, n_states). Row s of an interior state is a*(.|s), with
        support inside that of p(.|s); where no desirable state is reachable
        (``G[z](s) = 0``) the row falls back to p(.|s). Boundary rows are self-loops (absorbing).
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
