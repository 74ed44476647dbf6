"""LMDP builders for the solve benchmarks (self-contained; no import of ``envs``).

Every builder returns an :class:`~mlmdp_marl.LMDP` whose interior states are the cells (in row-major
order) and whose last state is one goal exit (boundary, reward 0). Passive dynamics are uniform over
the allowed moves; a goal cell counts the exit as one more move and its row is renormalised.
Interior rewards are ``reward`` (default -0.1), temperature 1 (the defaults).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from mlmdp_marl import LMDP

__all__ = ["corridor", "grid_lmdp", "rooms_corridor", "rooms_mask", "square_grid"]

INTERIOR_REWARD = -0.1


def corridor(n_cells: int = 200, *, reward: float = INTERIOR_REWARD) -> LMDP:
    """Lazy 1-D chain of ``n_cells`` cells, goal exit entered from the right-most cell.

    p(.|s) is uniform over {s-1, s, s+1} inside the corridor and 1/2-1/2 at the left end; the
    right-most cell spreads 1/3 over {s-1, s, exit}.
    """
    return grid_lmdp(np.ones((1, n_cells), dtype=bool), [(0, n_cells - 1)], reward=reward)


def rooms_mask(n_rooms: int = 20, room_size: int = 5) -> np.ndarray:
    """Free cells of the corridor of rooms (Fig. 4 of the paper): 5 x 119 for 20 rooms of 5 x 5.

    Room r occupies columns ``6r .. 6r+4``; the wall column ``6r+5`` is solid except a door in the
    middle row. 20 rooms give 500 room cells + 19 doors = 519 cells.
    """
    width = n_rooms * room_size + (n_rooms - 1)
    mask = np.ones((room_size, width), dtype=bool)
    walls = np.arange(room_size, width, room_size + 1)
    mask[:, walls] = False
    mask[room_size // 2, walls] = True
    return mask


def rooms_corridor(*, reward: float = INTERIOR_REWARD) -> LMDP:
    """519-cell corridor of 20 rooms with a goal exit from the centre cell of the last room."""
    mask = rooms_mask()
    return grid_lmdp(mask, [(2, mask.shape[1] - 3)], reward=reward)


def square_grid(side: int, *, goal_block: int = 2, reward: float = INTERIOR_REWARD) -> LMDP:
    """``side x side`` open grid; the goal exit is entered from the ``goal_block``-square corner."""
    mask = np.ones((side, side), dtype=bool)
    goals = [(r, c) for r in range(goal_block) for c in range(goal_block)]
    return grid_lmdp(mask, goals, reward=reward)


def grid_lmdp(
    mask: np.ndarray, goal_cells: list[tuple[int, int]], *, reward: float = INTERIOR_REWARD
) -> LMDP:
    """LMDP of a 4-neighbour grid, passive uniform over stay + valid moves (+ exit at goals).

    Vectorised over cells: no Python loop touches more than the five move directions.

    Args:
        mask: boolean array (rows, cols); True where a cell is free.
        goal_cells: (row, col) free cells from which the single goal exit can be entered.
        reward: interior reward r_i of every cell.
    """
    mask = np.asarray(mask, dtype=bool)
    n_rows, n_cols = mask.shape
    index = np.full(mask.shape, -1, dtype=np.int64)
    index[mask] = np.arange(int(mask.sum()))
    n_cells = int(mask.sum())
    exit_state = n_cells
    is_goal = np.zeros(mask.shape, dtype=bool)
    for r, c in goal_cells:
        if not mask[r, c]:
            raise ValueError(f"goal cell {(r, c)} is not free")
        is_goal[r, c] = True

    sources, targets = [], []
    padded = np.pad(index, 1, constant_values=-1)
    for dr, dc in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)):
        neighbour = padded[1 + dr : 1 + dr + n_rows, 1 + dc : 1 + dc + n_cols]
        valid = mask & (neighbour >= 0)
        sources.append(index[valid])
        targets.append(neighbour[valid])
    sources.append(index[is_goal])
    targets.append(np.full(int(is_goal.sum()), exit_state, dtype=np.int64))
    sources.append(np.array([exit_state]))  # absorbing self-loop (ignored by the solves)
    targets.append(np.array([exit_state]))
    rows = np.concatenate(sources)
    cols = np.concatenate(targets)
    counts = np.bincount(rows, minlength=n_cells + 1).astype(np.float64)
    n = n_cells + 1
    passive = sp.csr_array((1.0 / counts[rows], (rows, cols)), shape=(n, n))
    state_reward = np.full(n, float(reward))
    state_reward[exit_state] = 0.0
    return LMDP(passive, state_reward, np.array([exit_state]))
