"""The construction of the public MATLAB HMLMDP code (tomov/RL), as an option.

Not the project's default (that is :func:`mlmdp_marl.hierarchy.build_hierarchy`); this module exists
to test our numerics against the reference numbers in ``tests/data/matlab-hmlmdp`` and to
measure how the two constructions differ (``docs/matlab_comparison.md``). Its conventions:

- Squares are numbered column-major (MATLAB); every free square is an interior state with reward
  ``state_reward``. Walls are dropped (in the MATLAB code they are interior states with all-zero
  columns, unreachable, z = 0); ``MatlabGrid.square_ids`` maps our states back to 1-based ids.
- Passive weights: 2 for staying, 1 per in-map, non-wall 4-neighbour, normalised. A square with a
  boundary copy (``$`` and digits; every square when ``full``) has its row scaled by 0.95 and mass
  0.05 exactly into its copy. Copies are *real exits* here (our default keeps them virtual).
- Map subtasks ``S``: the square's row scaled by 0.95 and 0.05 into its subtask state. NMF
  subtasks: raw access ``alpha D / max(D)`` and the whole augmented row normalised (E12).
- Higher layer: interior = subtasks with the constant reward ``state_reward``; each gets its own
  exit with mass 0.05, and the subtask block is ``0.95 N(Pt F Pt^T)``, the first-exit distribution
  conditioned on exiting into a subtask; the real boundary is not part of the higher layer.
- Higher-layer boundary rewards ``lambda log(Pt z)`` of the lower task's desirability from the real
  boundary alone (subtask weights 0); instruction scale beta_r = 100.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.special import logsumexp

from mlmdp_marl.hierarchy import (
    FirstExitFlows,
    HierarchyLayer,
    augment_layer,
    first_exit_flows,
)
from mlmdp_marl.lmdp import LMDP
from mlmdp_marl.readonly import read_only

__all__ = [
    "MATLAB_INSTRUCTION_SCALE",
    "MatlabGrid",
    "MatlabHierarchy",
    "build_matlab_hierarchy",
    "matlab_grid_lmdp",
    "matlab_higher_boundary_reward",
    "matlab_higher_layer_lmdp",
    "matlab_task_reward",
]

MATLAB_INSTRUCTION_SCALE = 100.0
ABSORBING_CHARACTERS = frozenset("$0123456789")
MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


@dataclass(frozen=True, eq=False)
class MatlabGrid:
    """A map under the MATLAB conventions, in row form.

    Attributes:
        lmdp: states = free squares (interior, column-major order), then one boundary copy per
            absorbing square (every square, walls included, when ``full``) in column-major order.
        text_map: the map lines.
        square_ids: 1-based MATLAB id of every interior state, shape (n_interior,).
        copy_square_ids: 1-based MATLAB id of the square of every boundary copy, shape
            (n_boundary,). Copies of walls are unreachable (their basis columns are 0).
        subtask_square_ids: 1-based ids of the ``S`` squares (column-major order).
        n_squares: rows x cols of the map.
    """

    lmdp: LMDP
    text_map: tuple[str, ...]
    square_ids: np.ndarray
    copy_square_ids: np.ndarray
    subtask_square_ids: np.ndarray
    n_squares: int

    def interior_index(self, square_id: int) -> int:
        """Our interior state of a 1-based MATLAB square id."""
        where = np.flatnonzero(self.square_ids == square_id)
        if where.size == 0:
            raise ValueError(f"square {square_id} is a wall or outside the map")
        return int(where[0])


def matlab_grid_lmdp(
    text_map: Sequence[str],
    *,
    full: bool = False,
    state_reward: float = -1.0,
    copy_mass: float = 0.05,
    stay_weight: float = 2.0,
    temperature: float = 1.0,
) -> MatlabGrid:
    """The plain MLMDP of ``LMDP.m``/``MLMDP.m`` on a map (``#`` walls), in row form.

    Boundary rewards are placeholders (0); the task is set through the basis weights.
    """
    lines = tuple(text_map)
    n_rows, n_cols = len(lines), len(lines[0])
    is_wall = np.array([[ch == "#" for ch in line] for line in lines])
    square_id = (np.arange(n_cols)[None, :] * n_rows + np.arange(n_rows)[:, None]) + 1
    free = [(r, c) for c in range(n_cols) for r in range(n_rows) if not is_wall[r, c]]
    index = {cell: i for i, cell in enumerate(free)}
    copies = [
        (r, c)
        for c in range(n_cols)
        for r in range(n_rows)
        if full or lines[r][c] in ABSORBING_CHARACTERS
    ]
    n_i = len(free)
    n = n_i + len(copies)
    copy_of = {cell: n_i + j for j, cell in enumerate(copies)}
    rows, cols, values = [], [], []
    for s, (r, c) in enumerate(free):
        targets, weights = [s], [stay_weight]
        for dr, dc in MOVES:
            rr, cc = r + dr, c + dc
            if 0 <= rr < n_rows and 0 <= cc < n_cols and not is_wall[rr, cc]:
                targets.append(index[(rr, cc)])
                weights.append(1.0)
        probabilities = np.array(weights) / np.sum(weights)
        if (r, c) in copy_of:
            probabilities = probabilities * (1.0 - copy_mass)
            targets.append(copy_of[(r, c)])
            probabilities = np.append(probabilities, copy_mass)
        rows.extend([s] * len(targets))
        cols.extend(targets)
        values.extend(probabilities)
    passive = sp.csr_array((values, (rows, cols)), shape=(n, n))
    reward = np.concatenate([np.full(n_i, float(state_reward)), np.zeros(len(copies))])
    lmdp = LMDP(passive, reward, np.arange(n_i, n), temperature)
    subtasks = [square_id[r, c] for c in range(n_cols) for r in range(n_rows) if lines[r][c] == "S"]
    return MatlabGrid(
        lmdp,
        lines,
        read_only(np.array([square_id[cell] for cell in free], dtype=np.int64)),
        read_only(np.array([square_id[cell] for cell in copies], dtype=np.int64)),
        read_only(np.array(subtasks, dtype=np.int64)),
        n_rows * n_cols,
    )


def matlab_subtask_access(
    grid: MatlabGrid,
    subtask_factors: np.ndarray | None = None,
    *,
    alpha: float = 0.05,
    subtask_mass: float = 0.05,
) -> np.ndarray:
    """Raw access (n_interior, n_subtasks) that makes E12 reproduce ``AMLMDP.m``.

    Map subtasks: ``subtask_mass / (1 - subtask_mass)`` at the S square, so that the E12 row
    normalisation scales the row by ``1 - subtask_mass`` and puts ``subtask_mass`` on the subtask.
    NMF subtasks: ``alpha D / max(D)`` with D of shape (n_squares, k) over all MATLAB squares
    (walls included; their rows must be 0).
    """
    if subtask_factors is None:
        k = grid.subtask_square_ids.size
        access = np.zeros((grid.lmdp.n_interior, k))
        for t, square in enumerate(grid.subtask_square_ids):
            access[grid.interior_index(int(square)), t] = subtask_mass / (1.0 - subtask_mass)
        return access
    D = np.asarray(subtask_factors, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != grid.n_squares:
        raise ValueError(
            f"subtask_factors must have shape (n_squares={grid.n_squares}, k); got {D.shape}"
        )
    walls = np.setdiff1d(np.arange(1, grid.n_squares + 1), grid.square_ids)
    if np.any(D[walls - 1] != 0):
        raise ValueError("subtask_factors must be 0 on wall squares (they are unreachable)")
    return alpha * D[grid.square_ids - 1] / D.max()


def matlab_higher_layer_lmdp(
    layer: HierarchyLayer,
    *,
    exit_mass: float = 0.05,
    flows: FirstExitFlows | None = None,
) -> LMDP:
    """``HMLMDP.m``'s higher layer: ``[(1 - exit_mass) N(Pt F Pt^T), exit_mass I]`` (row form).

    States: the k subtasks (interior, constant reward = mean lower interior reward), then one exit
    per subtask (boundary, reward placeholder 0; see :func:`matlab_higher_boundary_reward`).
    """
    flows = flows or first_exit_flows(layer)
    k = layer.n_subtasks
    block = flows.subtask_to_subtask
    conditional = block / block.sum(axis=1, keepdims=True)
    top = np.hstack([(1.0 - exit_mass) * conditional, exit_mass * np.eye(k)])
    bottom = np.hstack([np.zeros((k, k)), np.eye(k)])
    lower = layer.lmdp
    r_i = lower.state_reward[lower.interior_states].mean()
    reward = np.concatenate([np.full(k, r_i), np.zeros(k)])
    return LMDP(
        sp.csr_array(np.vstack([top, bottom])), reward, np.arange(k, 2 * k), lower.temperature
    )


def matlab_higher_boundary_reward(layer: HierarchyLayer, boundary_reward: np.ndarray) -> np.ndarray:
    """``rb_next_level = lambda log(Pt z)``: z from the real boundary only, Pt the E12 access.

    Args:
        layer: the lower layer.
        boundary_reward: its real boundary rewards, shape (n_boundary,).

    Returns:
        shape (n_subtasks,); computed in log space.
    """
    aug = layer.augmented_lmdp
    interior = aug.interior_states
    log_z = layer.log_desirability(boundary_reward, np.full(layer.n_subtasks, -np.inf), interior)
    access = aug.passive_dynamics[interior][:, layer.subtask_states].toarray()  # Pt^T
    with np.errstate(divide="ignore"):
        log_access = np.log(access)
    return aug.temperature * logsumexp(log_access + log_z[:, None], axis=0)


def matlab_task_reward(grid: MatlabGrid, *, goal: float = 7.0) -> np.ndarray:
    """``init_sample``'s real boundary rewards: ``goal`` at the ``$`` copy, -inf elsewhere."""
    reward = np.full(grid.lmdp.n_boundary, -np.inf)
    for j, square in enumerate(grid.copy_square_ids):
        r, c = (square - 1) % len(grid.text_map), (square - 1) // len(grid.text_map)
        if grid.text_map[r][c] == "$":
            reward[j] = goal
    return reward


@dataclass(frozen=True, eq=False)
class MatlabHierarchy:
    """Two layers built as ``HMLMDP.m`` does.

    Attributes:
        grid: the map and the plain MLMDP.
        lower: the augmented lower layer (E12 with MATLAB's access; basis = ``L1_Zi``).
        higher: the higher layer (no subtasks of its own; basis = ``L2_Zi``).
        flows: the lower layer's first-exit flows (``Pt F Pt^T`` and ``P_b F Pt^T``).
    """

    grid: MatlabGrid
    lower: HierarchyLayer
    higher: HierarchyLayer
    flows: FirstExitFlows


def build_matlab_hierarchy(
    text_map: Sequence[str],
    *,
    subtask_factors: np.ndarray | None = None,
    state_reward: float = -1.0,
    alpha: float = 0.05,
) -> MatlabHierarchy:
    """``HMLMDP(map)`` (map subtasks) or ``HMLMDP(map, true, k)`` (given NMF factors D).

    Args:
        text_map: the reference ``map.txt`` lines.
        subtask_factors: None for the map's ``S`` subtasks; else the NMF factor D of shape
            (n_squares, k) over all squares (``NMF_D.csv``), which also switches on ``full``.
        state_reward: ``LMDP.R_I`` (-1 in the code, -0.1 in case E).
        alpha: the access scale of NMF subtasks.
    """
    full = subtask_factors is not None
    grid = matlab_grid_lmdp(text_map, full=full, state_reward=state_reward)
    access = matlab_subtask_access(grid, subtask_factors, alpha=alpha)
    lower = augment_layer(grid.lmdp, access, layer=0)
    flows = first_exit_flows(lower)
    higher = augment_layer(matlab_higher_layer_lmdp(lower, flows=flows), None, layer=1)
    return MatlabHierarchy(grid, lower, higher, flows)
