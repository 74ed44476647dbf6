"""Small LMDP builders and independent dense references for the core tests.

Everything here is written from the equations of Todorov and Saxe et al. (``P[s, s_next]``,
rows sum to one), with dense numpy, and never calls the solver under test.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from hypothesis import strategies as st

from mlmdp_marl import LMDP

__all__ = [
    "chain_lmdps",
    "corridor_log_desirability",
    "dense_blocks",
    "dense_desirability",
    "grid_lmdp",
    "grid_lmdps",
    "lazy_corridor",
    "random_chain",
    "random_grid",
]


def lazy_corridor(
    n_interior: int,
    *,
    reward: float = -0.1,
    temperature: float = 1.0,
    goal_reward: float = 0.0,
    left_exit_reward: float | None = None,
) -> LMDP:
    """A lazy 1-D corridor: stay, left and right with probability 1/3 each.

    With ``left_exit_reward is None`` the interior states are ``0 .. n_interior - 1``, the left
    wall reflects (row 0 stays with 2/3) and state ``n_interior`` is the goal exit. Otherwise state
    0 is a second exit with that reward, the interior states are ``1 .. n_interior`` and the goal
    exit is ``n_interior + 1``.
    """
    third = 1.0 / 3.0
    if left_exit_reward is None:
        n = n_interior + 1
        rows, cols, vals = [], [], []
        for s in range(n_interior):
            for t, p in ((s - 1, third), (s, third), (s + 1, third)):
                rows.append(s)
                cols.append(max(t, 0))
                vals.append(p)
        rows.append(n - 1)
        cols.append(n - 1)
        vals.append(1.0)
        reward_vector = np.full(n, reward, dtype=np.float64)
        reward_vector[n - 1] = goal_reward
        boundary = [n - 1]
    else:
        n = n_interior + 2
        rows, cols, vals = [0, n - 1], [0, n - 1], [1.0, 1.0]
        for s in range(1, n_interior + 1):
            for t in (s - 1, s, s + 1):
                rows.append(s)
                cols.append(t)
                vals.append(third)
        reward_vector = np.full(n, reward, dtype=np.float64)
        reward_vector[0] = left_exit_reward
        reward_vector[n - 1] = goal_reward
        boundary = [0, n - 1]
    P = sp.csr_array((vals, (rows, cols)), shape=(n, n))
    return LMDP(P, reward_vector, np.array(boundary), temperature)


def random_chain(
    n_states: int,
    rng: np.random.Generator,
    *,
    boundary_states: np.ndarray | None = None,
    n_boundary: int = 2,
    reward_range: tuple[float, float] = (-2.0, -0.01),
    boundary_reward_range: tuple[float, float] = (-1.0, 0.0),
    temperature: float = 1.0,
    long_range_edges: int = 0,
    reward: np.ndarray | None = None,
) -> LMDP:
    """A nearest-neighbour chain with random stay/left/right probabilities (all positive).

    The walls reflect. ``boundary_states`` default: ``n_boundary`` random distinct states.
    ``long_range_edges`` random extra jumps make the dynamics non-tridiagonal. Every state reaches
    every other one, so any non-empty boundary set gives a valid first-exit problem. ``reward``
    (shape (n_states,)) overrides the random rewards drawn from the two ranges.
    """
    weights = np.zeros((n_states, n_states))
    for s in range(n_states):
        for t in (s - 1, s, s + 1):
            weights[s, min(max(t, 0), n_states - 1)] += rng.uniform(0.2, 1.0)
    for _ in range(long_range_edges):
        s, t = rng.integers(n_states, size=2)
        weights[s, t] += rng.uniform(0.05, 0.5)
    if boundary_states is None:
        boundary_states = rng.choice(n_states, size=n_boundary, replace=False)
    return _finish(
        weights, rng, boundary_states, reward_range, boundary_reward_range, temperature, reward
    )


def grid_lmdp(
    height: int,
    width: int,
    boundary_states: np.ndarray,
    *,
    reward: float | np.ndarray = -0.1,
    boundary_reward: float | np.ndarray = 0.0,
    temperature: float = 1.0,
) -> LMDP:
    """A lazy grid walk: stay or step to each of the 4 neighbours with equal weight (walls reflect).

    States are ``row * width + col``.
    """
    n = height * width
    rows, cols, vals = [], [], []
    for r in range(height):
        for c in range(width):
            s = r * width + c
            for dr, dc in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
                rr = min(max(r + dr, 0), height - 1)
                cc = min(max(c + dc, 0), width - 1)
                rows.append(s)
                cols.append(rr * width + cc)
                vals.append(0.2)
    P = sp.csr_array((vals, (rows, cols)), shape=(n, n))  # duplicates (walls) are summed
    boundary_states = np.asarray(boundary_states)
    reward_vector = np.broadcast_to(np.asarray(reward, dtype=np.float64), (n,)).copy()
    reward_vector[boundary_states] = boundary_reward
    return LMDP(P, reward_vector, boundary_states, temperature)


def random_grid(
    height: int,
    width: int,
    rng: np.random.Generator,
    *,
    boundary_states: np.ndarray | None = None,
    n_boundary: int = 1,
    reward_range: tuple[float, float] = (-2.0, -0.01),
    boundary_reward_range: tuple[float, float] = (-1.0, 0.0),
    temperature: float = 1.0,
    reward: np.ndarray | None = None,
) -> LMDP:
    """A grid walk with random positive weights on stay and the 4 neighbours (walls reflect).

    States are ``row * width + col``; ``reward`` overrides the random rewards.
    """
    n = height * width
    weights = np.zeros((n, n))
    for r in range(height):
        for c in range(width):
            s = r * width + c
            for dr, dc in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
                rr = min(max(r + dr, 0), height - 1)
                cc = min(max(c + dc, 0), width - 1)
                weights[s, rr * width + cc] += rng.uniform(0.1, 1.0)
    if boundary_states is None:
        boundary_states = rng.choice(n, size=n_boundary, replace=False)
    return _finish(
        weights, rng, boundary_states, reward_range, boundary_reward_range, temperature, reward
    )


def _finish(
    weights, rng, boundary_states, reward_range, boundary_reward_range, temperature, reward
):
    n = weights.shape[0]
    P = weights / weights.sum(axis=1, keepdims=True)
    boundary_states = np.sort(np.asarray(boundary_states, dtype=np.int64))
    if reward is None:
        reward = rng.uniform(*reward_range, size=n)
        reward[boundary_states] = rng.uniform(*boundary_reward_range, size=boundary_states.size)
    return LMDP(sp.csr_array(P), reward, boundary_states, temperature)


def dense_blocks(lmdp: LMDP) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(interior, boundary, P_II, P_IB) from the dense passive matrix and a boolean mask."""
    P = lmdp.passive_dynamics.toarray()
    is_boundary = np.zeros(lmdp.n_states, dtype=bool)
    is_boundary[np.asarray(lmdp.boundary_states)] = True
    interior = np.flatnonzero(~is_boundary)
    boundary = np.flatnonzero(is_boundary)
    return interior, boundary, P[np.ix_(interior, interior)], P[np.ix_(interior, boundary)]


def dense_desirability(lmdp: LMDP, boundary_desirability: np.ndarray | None = None) -> np.ndarray:
    """z over all states from Todorov's form (E2'), solved densely with numpy.

    ``(diag(exp(c_I)) - P_II) z_I = P_IB z_B`` with the state cost ``c = -r / lambda``.
    ``boundary_desirability`` may have a task axis (n_boundary, n_tasks).
    """
    interior, boundary, P_II, P_IB = dense_blocks(lmdp)
    reward = np.asarray(lmdp.state_reward, dtype=np.float64)
    if boundary_desirability is None:
        with np.errstate(over="ignore"):
            z_B = np.exp(reward[boundary] / lmdp.temperature)
    else:
        z_B = np.asarray(boundary_desirability, dtype=np.float64)
    cost = -reward[interior] / lmdp.temperature
    A = np.diag(np.exp(cost)) - P_II
    z = np.zeros((lmdp.n_states,) + z_B.shape[1:])
    z[interior] = np.linalg.solve(A, P_IB @ z_B)
    z[boundary] = z_B
    return z


def corridor_log_desirability(
    n_interior: int,
    *,
    reward: float = -0.1,
    temperature: float = 1.0,
    goal_reward: float = 0.0,
    left: str = "wall",
) -> np.ndarray:
    """log z of :func:`lazy_corridor` with its goal on the right, by a log-space Thomas sweep.

    ``left="wall"``: the reflecting corridor of ``lazy_corridor(n_interior)`` (states
    ``0 .. n_interior``). ``left="zero_exit"``: the two-exit corridor of
    ``lazy_corridor(n_interior, left_exit_reward=-inf)`` (states ``0 .. n_interior + 1``, state 0
    an exit of desirability 0).

    Thomas algorithm in ratio form: write z_s = t_s z_{s+1}. With g = exp(r / lambda) / 3 the
    Bellman rows are z_s = g (z_{s-1} + z_s + z_{s+1}) in the bulk, z_0 = g (2 z_0 + z_1) at the
    wall and z_1 = g (0 + z_1 + z_2) next to a zero exit, so t = g / (1 - 2 g) at the wall,
    t = g / (1 - g) next to the zero exit, and t_s = g / (1 - g - g t_{s-1}) after that. Every
    term is positive (no cancellation), and log z_s = log z_goal + sum_{k >= s} log t_k needs no
    exponential of a large number, so it is exact to rounding at any length. The suffix sums are
    compensated (Neumaier), so their error does not grow with the length.
    """
    g = math.exp(reward / temperature) / 3.0
    offset = 0 if left == "wall" else 1
    if left not in ("wall", "zero_exit"):
        raise ValueError(f"left must be 'wall' or 'zero_exit'; got {left!r}")
    log_t = np.empty(n_interior)
    t = g / (1.0 - 2.0 * g) if left == "wall" else g / (1.0 - g)
    log_t[0] = math.log(t)
    for k in range(1, n_interior):
        t = g / (1.0 - g - g * t)
        log_t[k] = math.log(t)
    log_z = np.full(n_interior + 1 + offset, -np.inf)
    log_z[-1] = goal_reward / temperature
    total, compensation = goal_reward / temperature, 0.0
    for k in range(n_interior - 1, -1, -1):
        term = float(log_t[k])
        updated = total + term
        if abs(total) >= abs(term):
            compensation += (total - updated) + term
        else:
            compensation += (term - updated) + total
        total = updated
        log_z[k + offset] = total + compensation
    return log_z


# --------------------------------------------------------------------------------------------
# hypothesis strategies
# --------------------------------------------------------------------------------------------


@st.composite
def chain_lmdps(draw, *, max_states: int = 25, minus_inf_exits: bool = True) -> LMDP:
    """Random chains: size, interior rewards in [-2, -0.01], a random boundary set, a seed for
    the transition probabilities (and a few long-range jumps), exit rewards in [-1, 0] or -inf."""
    n = draw(st.integers(2, max_states))
    return _draw_lmdp(
        draw,
        n,
        minus_inf_exits,
        lambda rng, b, r, lam: random_chain(
            n,
            rng,
            boundary_states=b,
            reward=r,
            temperature=lam,
            long_range_edges=draw(st.integers(0, 3)),
        ),
    )


@st.composite
def grid_lmdps(draw, *, max_side: int = 6, minus_inf_exits: bool = True) -> LMDP:
    """Random small grids (1x2 .. 6x6) with random weights, rewards and boundary sets."""
    height = draw(st.integers(1, max_side))
    width = draw(st.integers(2 if height == 1 else 1, max_side))
    return _draw_lmdp(
        draw,
        height * width,
        minus_inf_exits,
        lambda rng, b, r, lam: random_grid(
            height, width, rng, boundary_states=b, reward=r, temperature=lam
        ),
    )


def _draw_lmdp(draw, n, minus_inf_exits, build):
    boundary = sorted(draw(st.sets(st.integers(0, n - 1), min_size=1, max_size=max(1, n // 2))))
    reward = np.array(draw(st.lists(st.floats(-2.0, -0.01), min_size=n, max_size=n)))
    exit_reward = st.floats(-1.0, 0.0)
    if minus_inf_exits:
        exit_reward = exit_reward | st.just(-np.inf)
    exits = draw(st.lists(exit_reward, min_size=len(boundary), max_size=len(boundary)))
    reward[boundary] = exits
    temperature = draw(st.sampled_from([1.0, 0.5, 2.0]))
    seed = draw(st.integers(0, 2**32 - 1))
    return build(np.random.default_rng(seed), np.array(boundary), reward, temperature)
