"""Grid layouts parsed from text maps: cells, moves, rooms, doors and passive dynamics.

A map is one line per row, with the characters

====  =======================================================
``#``  wall
``.``  floor
``D``  door (floor that joins two rooms)
``S``  start (floor where foragers begin)
====  =======================================================

Everything outside the map is wall, so a map needs no outer border. Coordinates are
``(row, col)`` with the origin ``(0, 0)`` at the top-left cell; rows increase downward and
columns to the right. States number the non-wall cells ``0 .. n_states - 1`` in row-major
order. Rooms are the 4-connected regions of floor once the doors are removed, numbered by
their first state; doors belong to no room (``room_of(door) == -1``).

Actions (shared by every environment in :mod:`envs`): ``0`` stay, ``1`` up, ``2`` down,
``3`` left, ``4`` right. A move into a wall (or off the map) leaves the forager where it is.
"""

from __future__ import annotations

import os
import textwrap
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import csgraph

from envs import _identity  # noqa: F401  (refuses a foreign top-level 'envs')

WALL, FLOOR, DOOR, START = "#", ".", "D", "S"
MAP_CHARACTERS = frozenset(WALL + FLOOR + DOOR + START)

ACTION_NAMES = ("stay", "up", "down", "left", "right")
# (row delta, column delta) per action, in action order.
ACTION_DELTAS = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)], dtype=np.int64)
N_ACTIONS = len(ACTION_NAMES)

IntArray = npt.NDArray[np.int64]


class MapError(ValueError):
    """A text map that cannot be a layout; the message names the line and column."""


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=True)
class GridLayout:
    """A grid world parsed from a text map (see the module docstring for the format).

    Two layouts are equal when their maps are equal; ``text`` holds the map normalised (no
    indentation, trailing spaces or surrounding blank lines). All arrays are read-only.

    Args:
        text: the map, one line per row. Common indentation and blank lines before the
            first and after the last row are ignored, so a triple-quoted string works.

    Attributes:
        rows, cols: the map's size in cells.
        n_states: number of non-wall cells.
        cells: array of shape (n_states, 2), ``(row, col)`` of each state.
        state_grid: array of shape (rows, cols), the state at each cell, -1 for walls.
        move_table: array of shape (n_states, 5), the next state of each action.
        room_labels: array of shape (n_states,), the room of each state, -1 for doors.
        n_rooms: number of rooms.
        door_states: array of the door states, ascending.
        start_states: array of the ``S`` states in row-major order; ``[0]`` if the map has none.

    Raises:
        MapError (a ValueError): unknown character, rows of different widths, no floor, a
            region unreachable from the rest, or a door that does not join two rooms.
    """

    text: str
    rows: int = field(init=False, compare=False)
    cols: int = field(init=False, compare=False)
    n_states: int = field(init=False, compare=False)
    cells: IntArray = field(init=False, compare=False, repr=False)
    state_grid: IntArray = field(init=False, compare=False, repr=False)
    move_table: IntArray = field(init=False, compare=False, repr=False)
    room_labels: IntArray = field(init=False, compare=False, repr=False)
    n_rooms: int = field(init=False, compare=False)
    door_states: IntArray = field(init=False, compare=False, repr=False)
    start_states: IntArray = field(init=False, compare=False, repr=False)
    _room_cells: tuple[IntArray, ...] = field(init=False, compare=False, repr=False)
    _neighbours: tuple[IntArray, ...] = field(init=False, compare=False, repr=False)
    _passive: sparse.csr_array = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.text, str):
            raise TypeError(f"GridLayout needs the map as a str, got {type(self.text).__name__}")
        grid, line_numbers = _parse_characters(self.text)
        rows, cols = grid.shape
        wall = grid == WALL
        n_states = int((~wall).sum())
        if n_states == 0:
            raise MapError("map has no floor: every cell is a wall '#'")
        state_grid = np.full((rows, cols), -1, dtype=np.int64)
        state_grid[~wall] = np.arange(n_states)
        cells = np.argwhere(~wall).astype(np.int64)

        def where(state: int) -> str:
            row, col = cells[state]
            return _location(line_numbers, int(row), int(col))

        move_table = _move_table(state_grid, cells)
        _check_connected(move_table, where)
        is_door = grid[~wall] == DOOR
        room_labels, n_rooms = _label_rooms(move_table, is_door)
        _check_doors(move_table, is_door, room_labels, where)

        starts = np.flatnonzero(grid[~wall] == START)
        if starts.size == 0:
            starts = np.zeros(1, dtype=np.int64)
        room_cells = tuple(
            _read_only(np.flatnonzero(room_labels == room).astype(np.int64))
            for room in range(n_rooms)
        )
        neighbours = tuple(
            _read_only(np.array(list(dict.fromkeys(row.tolist())), dtype=np.int64))
            for row in move_table
        )
        set_field = object.__setattr__
        set_field(self, "text", "\n".join("".join(row) for row in grid))
        set_field(self, "rows", int(rows))
        set_field(self, "cols", int(cols))
        set_field(self, "n_states", n_states)
        set_field(self, "cells", _read_only(cells))
        set_field(self, "state_grid", _read_only(state_grid))
        set_field(self, "move_table", _read_only(move_table))
        set_field(self, "room_labels", _read_only(room_labels))
        set_field(self, "n_rooms", n_rooms)
        set_field(self, "door_states", _read_only(np.flatnonzero(is_door).astype(np.int64)))
        set_field(self, "start_states", _read_only(starts.astype(np.int64)))
        set_field(self, "_room_cells", room_cells)
        set_field(self, "_neighbours", neighbours)
        set_field(self, "_passive", _uniform_passive(neighbours, n_states))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> GridLayout:
        """Read a map from a text file (UTF-8)."""
        with open(path, encoding="utf-8") as handle:
            return cls(handle.read())

    @classmethod
    def corridor(cls, n_states: int) -> GridLayout:
        """A 1 x ``n_states`` corridor, one room, starting at its left end (state 0)."""
        n_states = _positive_int("n_states", n_states)
        return cls(START + FLOOR * (n_states - 1))

    @classmethod
    def from_rooms_corridor(cls, n_rooms: int, room_size: int) -> GridLayout:
        """``n_rooms`` square rooms of ``room_size`` cells in a row, joined by single doors.

        The map is ``room_size`` rows by ``n_rooms * room_size + n_rooms - 1`` columns: room
        ``r`` occupies columns ``r * (room_size + 1)`` onward, each wall column between two
        rooms is solid except a door in the middle row (``room_size // 2``), and the start is
        room 0's centre. With 20 rooms of 5 x 5 this gives 500 room cells + 19 doors = 519
        states.
        """
        n_rooms = _positive_int("n_rooms", n_rooms)
        room_size = _positive_int("room_size", room_size)
        middle = room_size // 2
        lines = []
        for row in range(room_size):
            wall = DOOR if row == middle else WALL
            room_row = FLOOR * room_size
            first = room_row
            if row == middle:
                first = FLOOR * middle + START + FLOOR * (room_size - middle - 1)
            lines.append(wall.join([first] + [room_row] * (n_rooms - 1)))
        return cls("\n".join(lines))

    # -------------------------------------------------------------------- queries
    def state_of(self, row: int, col: int) -> int:
        """The state at cell ``(row, col)``; ValueError for a wall or a cell off the map."""
        if not (0 <= row < self.rows and 0 <= col < self.cols):
            raise ValueError(
                f"cell ({row}, {col}) is off the map of {self.rows} rows x {self.cols} columns"
            )
        state = int(self.state_grid[row, col])
        if state < 0:
            raise ValueError(f"cell ({row}, {col}) is a wall")
        return state

    def cell_of(self, state: int) -> tuple[int, int]:
        """The ``(row, col)`` of ``state``; ValueError if it is not in ``0 .. n_states - 1``."""
        self._check_state(state)
        row, col = self.cells[state]
        return int(row), int(col)

    def room_of(self, state: int) -> int:
        """The room of ``state`` (0 .. n_rooms - 1), or -1 for a door."""
        self._check_state(state)
        return int(self.room_labels[state])

    def room_cells(self, room: int) -> IntArray:
        """The states of ``room``, ascending (read-only array)."""
        if not 0 <= room < self.n_rooms:
            raise ValueError(f"room {room} does not exist; rooms are 0 .. {self.n_rooms - 1}")
        return self._room_cells[room]

    @property
    def rooms(self) -> tuple[IntArray, ...]:
        """The states of every room: ``rooms[r] == room_cells(r)``."""
        return self._room_cells

    def neighbours(self, state: int) -> IntArray:
        """The distinct next states of ``state``: itself first, then valid moves in action order."""
        self._check_state(state)
        return self._neighbours[state]

    def passive_dynamics(self) -> sparse.csr_array:
        """Uniform passive dynamics over {stay} and the valid moves (a fresh copy).

        Returns:
            csr_array of shape (n_states, n_states), float64; row ``s`` is the from-state and
            holds ``1 / len(neighbours(s))`` at each neighbour, so every row sums to 1.
        """
        return self._passive.copy()

    def _check_state(self, state: int) -> None:
        if isinstance(state, bool) or not isinstance(state, (int, np.integer)):
            raise ValueError(f"state must be an int, got {state!r}")
        if not 0 <= state < self.n_states:
            raise ValueError(f"state {state} is not in 0 .. {self.n_states - 1}")

    def __repr__(self) -> str:
        return (
            f"GridLayout(rows={self.rows}, cols={self.cols}, n_states={self.n_states}, "
            f"n_rooms={self.n_rooms}, n_doors={self.door_states.size})"
        )


# ------------------------------------------------------------------------ parsing helpers
def _parse_characters(text: str) -> tuple[np.ndarray, list[int]]:
    """The map as a (rows, cols) array of characters, and the text line of each row."""
    lines = textwrap.dedent(text).split("\n")
    numbered = [(number, line.rstrip()) for number, line in enumerate(lines, start=1)]
    while numbered and not numbered[0][1]:
        numbered.pop(0)
    while numbered and not numbered[-1][1]:
        numbered.pop()
    if not numbered:
        raise MapError("map is empty")
    width = len(numbered[0][1])
    for number, line in numbered:
        if len(line) != width:
            raise MapError(
                f"line {number} has {len(line)} columns but line {numbered[0][0]} has {width}; "
                "every row of the map must have the same width"
            )
        for col, char in enumerate(line):
            if char not in MAP_CHARACTERS:
                raise MapError(
                    f"unknown character {char!r} at line {number}, column {col + 1}; "
                    "use '#' wall, '.' floor, 'D' door, 'S' start"
                )
    grid = np.array([list(line) for _, line in numbered])
    return grid, [number for number, _ in numbered]


def _location(line_numbers: list[int], row: int, col: int) -> str:
    return f"line {line_numbers[row]}, column {col + 1} (cell ({row}, {col}))"


def _move_table(state_grid: IntArray, cells: IntArray) -> IntArray:
    """Next state for every (state, action); blocked moves stay."""
    rows, cols = state_grid.shape
    padded = np.full((rows + 2, cols + 2), -1, dtype=np.int64)
    padded[1:-1, 1:-1] = state_grid
    targets = padded[
        cells[:, None, 0] + 1 + ACTION_DELTAS[None, :, 0],
        cells[:, None, 1] + 1 + ACTION_DELTAS[None, :, 1],
    ]
    own = np.arange(len(cells), dtype=np.int64)[:, None]
    return np.where(targets >= 0, targets, own)


def _adjacency(move_table: IntArray, keep: np.ndarray) -> sparse.csr_array:
    """Symmetric adjacency between states where both ends satisfy ``keep``."""
    n_states = len(move_table)
    source = np.repeat(np.arange(n_states), move_table.shape[1])
    target = move_table.ravel()
    mask = keep[source] & keep[target] & (source != target)
    values = np.ones(int(mask.sum()))
    return sparse.csr_array((values, (source[mask], target[mask])), shape=(n_states, n_states))


def _check_connected(move_table: IntArray, where) -> None:
    everything = np.ones(len(move_table), dtype=bool)
    n_parts, labels = csgraph.connected_components(_adjacency(move_table, everything))
    if n_parts > 1:
        stray = int(np.flatnonzero(labels != labels[0])[0])
        raise MapError(
            f"the region containing {where(stray)} cannot be reached from the rest of the map "
            f"(the floor falls into {n_parts} separate regions)"
        )


def _label_rooms(move_table: IntArray, is_door: np.ndarray) -> tuple[IntArray, int]:
    """Room of each state (-1 for doors), rooms numbered by their first state."""
    floor = ~is_door
    _, labels = csgraph.connected_components(_adjacency(move_table, floor))
    room_labels = np.full(len(move_table), -1, dtype=np.int64)
    order: dict[int, int] = {}
    for state in np.flatnonzero(floor):
        room_labels[state] = order.setdefault(int(labels[state]), len(order))
    return room_labels, len(order)


def _check_doors(move_table: IntArray, is_door: np.ndarray, room_labels: IntArray, where) -> None:
    """Every connected group of doors must touch at least two different rooms."""
    if not is_door.any():
        return
    _, groups = csgraph.connected_components(_adjacency(move_table, is_door))
    for group in np.unique(groups[is_door]):
        members = np.flatnonzero(is_door & (groups == group))
        touched = set(room_labels[move_table[members].ravel()].tolist()) - {-1}
        if len(touched) < 2:
            raise MapError(
                f"the door at {where(int(members[0]))} does not join two rooms "
                f"(it touches {len(touched)})"
            )


def _uniform_passive(neighbours: tuple[IntArray, ...], n_states: int) -> sparse.csr_array:
    counts = np.array([len(row) for row in neighbours])
    indptr = np.concatenate([[0], np.cumsum(counts)])
    indices = np.concatenate(neighbours)
    data = np.repeat(1.0 / counts, counts)
    passive = sparse.csr_array((data, indices, indptr), shape=(n_states, n_states))
    passive.sort_indices()
    return passive


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)
