"""The layouts ``--layout`` takes: a layout name, a text-map file, or a map itself.

Names (:data:`LAYOUT_NAMES`):

``four_rooms``
    Sutton's 13 x 13 four rooms (104 states; ``envs.grid_foraging_v0.FOUR_ROOMS``).
``rooms_grid_4x5``
    4 x 5 rooms of 5 x 5 cells, each joined to its 4-neighbours by a door mid-wall (531
    states; the layout of docs/RESULTS.md's grid runs).

Without ``--layout`` the experiments run on the corridor of ``--rooms`` rooms of 5 x 5 cells
(``envs.rooms_foraging_v0``). A map is one line per row of ``#`` wall, ``.`` floor, ``D`` door,
``S`` start (see :mod:`envs.layout`).
"""

from __future__ import annotations

import os

__all__ = ["LAYOUT_NAMES", "layout_map", "resolve_layout", "rooms_grid_map"]

LAYOUT_NAMES = ("four_rooms", "rooms_grid_4x5")
"""The names :func:`resolve_layout` knows."""


def rooms_grid_map(n_rows: int, n_cols: int, room_size: int = 5) -> str:
    """A grid of ``n_rows`` x ``n_cols`` square rooms, each joined to its 4-neighbours by a door
    in the middle of the wall between them; ``S`` in the middle of the first room."""
    period = room_size + 1
    middle = room_size // 2
    lines = []
    for row in range(n_rows * period - 1):
        chars = []
        for col in range(n_cols * period - 1):
            wall_row, wall_col = row % period == room_size, col % period == room_size
            if wall_row and wall_col:
                chars.append("#")
            elif wall_row:
                chars.append("D" if col % period == middle else "#")
            elif wall_col:
                chars.append("D" if row % period == middle else "#")
            else:
                chars.append("S" if (row, col) == (middle, middle) else ".")
        lines.append("".join(chars))
    return "\n".join(lines)


def layout_map(name: str) -> str:
    """The map of the layout called ``name`` (one of :data:`LAYOUT_NAMES`).

    Raises:
        ValueError: an unknown name.
    """
    if name == "four_rooms":
        from envs.grid_foraging_v0 import FOUR_ROOMS

        return FOUR_ROOMS
    if name == "rooms_grid_4x5":
        return rooms_grid_map(4, 5)
    raise ValueError(f"layout name must be one of {', '.join(LAYOUT_NAMES)}; got {name!r}")


def resolve_layout(value: str) -> str:
    """The map text ``value`` stands for (a layout name, a map file, or a map), checked.

    Raises:
        ValueError: naming what was expected and what came: not a name and no such file, a
            file that cannot be read, or a map that is not a layout (``envs.layout.MapError``:
            an unknown character, rows of different widths, no floor, parts that cannot be
            reached, a door joining fewer than two rooms).
    """
    from envs.layout import MAP_CHARACTERS, GridLayout, MapError

    if not isinstance(value, str) or not value:
        raise ValueError(f"layout must be a layout name, a map file or a map; got {value!r}")
    names = ", ".join(LAYOUT_NAMES)
    if value in LAYOUT_NAMES:
        return layout_map(value)
    if os.path.isfile(value):
        try:
            with open(value, encoding="utf-8") as handle:
                text = handle.read()
        except (OSError, UnicodeDecodeError) as error:
            raise ValueError(f"cannot read the map file {value!r}: {error}") from None
        where = f"the map file {value!r}"
    elif "\n" in value or set(value.strip()) <= MAP_CHARACTERS:
        text, where = value, "the map"
    elif os.path.exists(value):
        raise ValueError(f"expected a map file or a layout name ({names}); got {value!r}, a folder")
    else:
        raise ValueError(
            f"expected a map file or a layout name ({names}); got {value!r} (no such file)"
        )
    try:
        GridLayout(text)
    except MapError as error:
        raise ValueError(f"expected a valid map; got {where}, which is not: {error}") from None
    return text
