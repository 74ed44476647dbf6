"""A tiny text-map -> LMDP builder for tests, benchmarks and examples (not the envs package).

Floor cells are the states, numbered row-major (top-left first). The passive dynamics are uniform
over "stay" and the valid 4-moves (moves into a wall or off the map are not available), with an
optional extra weight on staying. Goal cells (``$`` by default) are absorbing boundary states.

Maps are sequences of equal-length strings; ``#`` and ``w`` are walls, every other character is
floor. ``room_labels`` splits the floor into rooms at door cells (floor cells set in a wall line).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from mlmdp_marl.lmdp import LMDP

__all__ = [
    "FOUR_ROOMS_MAP",
    "WALL_CHARACTERS",
    "corridor_of_rooms_map",
    "floor_cells",
    "grid_lmdp",
    "grid_passive_dynamics",
    "room_labels",
]

WALL_CHARACTERS = frozenset("#w")
MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right

#: Sutton's 13x13 four-rooms (Sutton et al. 1999): 104 floor cells, doors at (3,6), (6,2), (7,9),
#: (10,6).
FOUR_ROOMS_MAP = (
    "#############",
    "#     #     #",
    "#     #     #",
    "#           #",
    "#     #     #",
    "#     #     #",
    "## ####     #",
    "#     ### ###",
    "#     #     #",
    "#     #     #",
    "#           #",
    "#     #     #",
    "#############",
)


def _check_map(text_map: Sequence[str]) -> tuple[str, ...]:
    lines = tuple(text_map) if not isinstance(text_map, str) else tuple(text_map.splitlines())
    if not lines or any(not isinstance(line, str) for line in lines):
        raise TypeError("text_map must be a non-empty sequence of strings")
    widths = {len(line) for line in lines}
    if len(widths) != 1 or 0 in widths:
        raise ValueError(f"text_map lines must all have the same non-zero length; got {widths}")
    return lines


def corridor_of_rooms_map(n_rooms: int = 20, room_size: int = 5) -> tuple[str, ...]:
    """The corridor of rooms (the paper's Fig. 4): ``room_size`` rows, rooms side by side.

    Room r spans columns ``(room_size + 1) r .. (room_size + 1) r + room_size - 1``; the wall column
    after it has one door in the middle row. 20 rooms of 5x5 give 5 rows x 119 columns and
    20 * 25 + 19 = 519 floor cells.
    """
    if n_rooms < 1 or room_size < 1:
        raise ValueError(f"n_rooms and room_size must be >= 1; got {n_rooms}, {room_size}")
    door_row = room_size // 2
    lines = []
    for row in range(room_size):
        wall = "." if row == door_row else "#"
        lines.append(wall.join(["." * room_size] * n_rooms))
    return tuple(lines)


def floor_cells(text_map: Sequence[str]) -> np.ndarray:
    """(row, col) of every floor cell in row-major order, shape (n_cells, 2)."""
    lines = _check_map(text_map)
    cells = [
        (r, c)
        for r, line in enumerate(lines)
        for c, ch in enumerate(line)
        if ch not in WALL_CHARACTERS
    ]
    return np.array(cells, dtype=np.int64).reshape(-1, 2)


def grid_passive_dynamics(
    text_map: Sequence[str], *, stay_weight: float = 1.0
) -> tuple[sp.csr_array, np.ndarray]:
    """Row-stochastic passive dynamics over the floor cells of a map.

    Args:
        text_map: equal-length strings.
        stay_weight: unnormalised weight of staying; each valid 4-neighbour has weight 1.

    Returns:
        (passive_dynamics of shape (n_cells, n_cells), cells of shape (n_cells, 2)).
    """
    lines = _check_map(text_map)
    cells = floor_cells(lines)
    n_rows, n_cols = len(lines), len(lines[0])
    index = np.full((n_rows, n_cols), -1, dtype=np.int64)
    index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    rows, cols, weights = [], [], []
    for s, (r, c) in enumerate(cells):
        rows.append(s)
        cols.append(s)
        weights.append(float(stay_weight))
        for dr, dc in MOVES:
            rr, cc = r + dr, c + dc
            if 0 <= rr < n_rows and 0 <= cc < n_cols and index[rr, cc] >= 0:
                rows.append(s)
                cols.append(int(index[rr, cc]))
                weights.append(1.0)
    n = len(cells)
    weight_matrix = sp.csr_array((weights, (rows, cols)), shape=(n, n))
    sums = np.asarray(weight_matrix.sum(axis=1)).ravel()
    return sp.csr_array(sp.diags_array(1.0 / sums) @ weight_matrix), cells


def grid_lmdp(
    text_map: Sequence[str],
    *,
    goal_cells: Sequence[tuple[int, int]] | None = None,
    state_reward: float = -0.1,
    goal_reward: float = 0.0,
    stay_weight: float = 1.0,
    temperature: float = 1.0,
) -> tuple[LMDP, np.ndarray]:
    """An LMDP on a map: floor cells are states, goal cells are absorbing boundary states.

    Args:
        text_map: equal-length strings; ``$`` cells are goals unless ``goal_cells`` is given.
        goal_cells: (row, col) of the boundary states (must be floor cells).
        state_reward: r_i at every interior cell.
        goal_reward: r_b at every goal cell.
        stay_weight: unnormalised weight of staying (1: uniform over stay and valid moves).
        temperature: lambda.

    Returns:
        (lmdp, cells) with cells of shape (n_cells, 2) in state order.
    """
    lines = _check_map(text_map)
    passive, cells = grid_passive_dynamics(lines, stay_weight=stay_weight)
    if goal_cells is None:
        goal_cells = [
            (r, c) for r, line in enumerate(lines) for c, ch in enumerate(line) if ch == "$"
        ]
    lookup = {(int(r), int(c)): s for s, (r, c) in enumerate(cells)}
    try:
        boundary = np.array(sorted(lookup[(int(r), int(c))] for r, c in goal_cells), dtype=np.int64)
    except KeyError as error:
        raise ValueError(f"goal_cells must be floor cells; {error.args[0]} is not") from error
    if boundary.size == 0:
        raise ValueError("grid_lmdp needs at least one goal cell ('$' or goal_cells)")
    passive = passive.tolil()
    for b in boundary:
        passive.rows[b] = [int(b)]
        passive.data[b] = [1.0]
    reward = np.full(len(cells), float(state_reward))
    reward[boundary] = goal_reward
    return LMDP(sp.csr_array(passive), reward, boundary, temperature), cells


def room_labels(text_map: Sequence[str]) -> np.ndarray:
    """Room id of every floor cell (row-major order), -1 for door cells, shape (n_cells,).

    A door is a floor cell whose two neighbours along one axis are floor and along the other are
    wall (or off-map). Rooms are the connected components of the remaining floor, numbered in
    order of their first (row-major) cell.
    """
    lines = _check_map(text_map)
    cells = floor_cells(lines)
    n_rows, n_cols = len(lines), len(lines[0])

    def is_floor(r: int, c: int) -> bool:
        return 0 <= r < n_rows and 0 <= c < n_cols and lines[r][c] not in WALL_CHARACTERS

    door = np.zeros(len(cells), dtype=bool)
    for s, (r, c) in enumerate(cells):
        vertical = is_floor(r - 1, c) and is_floor(r + 1, c)
        horizontal = is_floor(r, c - 1) and is_floor(r, c + 1)
        blocked_v = not is_floor(r - 1, c) and not is_floor(r + 1, c)
        blocked_h = not is_floor(r, c - 1) and not is_floor(r, c + 1)
        door[s] = (vertical and blocked_h) or (horizontal and blocked_v)
    passive, _ = grid_passive_dynamics(lines)
    keep = np.flatnonzero(~door)
    graph = passive[keep][:, keep]
    _, component = csgraph.connected_components(graph, directed=False)
    # renumber components by first appearance
    _, first = np.unique(component, return_index=True)
    order = np.argsort(np.argsort(first))
    labels = np.full(len(cells), -1, dtype=np.int64)
    labels[keep] = order[component]
    return labels
