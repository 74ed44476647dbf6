"""Text and numpy-only image rendering of a :class:`~envs.layout.GridLayout` with foragers.

No display and no pygame: ``ansi`` is a string, ``rgb_array`` a ``uint8`` array drawn with numpy.

Text legend: ``#`` wall, ``.`` floor, ``D`` door, ``*`` rewarded cell, ``0``-``9`` then
``a``-``z`` a forager (by index), ``@`` two or more foragers on one cell (or a forager whose
index has no character).

Image legend: walls dark grey, room floor white, doors tan, rewarded cells gold, each
forager a coloured square inset in its cell (several on one cell: the lowest index is drawn).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from envs.layout import GridLayout

AGENT_CHARACTERS = "0123456789abcdefghijklmnopqrstuvwxyz"
CROWD_CHARACTER = "@"
REWARD_CHARACTER = "*"

WALL_COLOUR = (64, 64, 64)
FLOOR_COLOUR = (245, 245, 245)
DOOR_COLOUR = (205, 170, 125)
REWARD_COLOUR = (255, 200, 0)
AGENT_COLOURS = np.array(
    [
        (31, 119, 180),
        (214, 39, 40),
        (44, 160, 44),
        (148, 103, 189),
        (255, 127, 14),
        (23, 190, 207),
        (227, 119, 194),
        (140, 86, 75),
        (127, 127, 127),
        (188, 189, 34),
    ],
    dtype=np.uint8,
)


class GridRenderer:
    """Draws one layout; the static background is built once.

    Args:
        layout: the grid to draw.
        cell_pixels: side of one cell in the ``rgb_array`` image.
    """

    def __init__(self, layout: GridLayout, cell_pixels: int = 8) -> None:
        self.layout = layout
        self.cell_pixels = int(cell_pixels)
        characters = np.full((layout.rows, layout.cols), "#", dtype="<U1")
        rows, cols = layout.cells[:, 0], layout.cells[:, 1]
        is_door = layout.room_labels < 0
        characters[rows, cols] = np.where(is_door, "D", ".")
        self._characters = characters
        colours = np.empty((layout.rows, layout.cols, 3), dtype=np.uint8)
        colours[:] = WALL_COLOUR
        colours[rows, cols] = np.where(is_door[:, None], DOOR_COLOUR, FLOOR_COLOUR)
        self._colours = colours

    def ansi(self, positions: Sequence[int], rewarded: Iterable[int]) -> str:
        """The grid as text, one line per row (legend in the module docstring).

        Args:
            positions: the state of each forager, in agent order.
            rewarded: the states that currently hold a reward.
        """
        characters = self._characters.copy()
        cells = self.layout.cells
        for state in rewarded:
            characters[cells[state, 0], cells[state, 1]] = REWARD_CHARACTER
        counts: dict[int, int] = {}
        for index, state in enumerate(positions):
            counts[state] = counts.get(state, 0) + 1
            crowded = counts[state] > 1 or index >= len(AGENT_CHARACTERS)
            mark = CROWD_CHARACTER if crowded else AGENT_CHARACTERS[index]
            characters[cells[state, 0], cells[state, 1]] = mark
        return "\n".join("".join(row) for row in characters)

    def rgb(self, positions: Sequence[int], rewarded: Iterable[int]) -> np.ndarray:
        """The grid as an image.

        Returns:
            uint8 array of shape (rows * cell_pixels, cols * cell_pixels, 3).
        """
        colours = self._colours.copy()
        cells = self.layout.cells
        rewarded = np.fromiter(rewarded, dtype=np.int64)
        if rewarded.size:
            colours[cells[rewarded, 0], cells[rewarded, 1]] = REWARD_COLOUR
        size = self.cell_pixels
        image = np.repeat(np.repeat(colours, size, axis=0), size, axis=1)
        inset = max(size // 4, 1) if size > 2 else 0
        for index in reversed(range(len(positions))):
            row, col = cells[positions[index]]
            top, left = row * size + inset, col * size + inset
            bottom, right = (row + 1) * size - inset, (col + 1) * size - inset
            image[top:bottom, left:right] = AGENT_COLOURS[index % len(AGENT_COLOURS)]
        return image
