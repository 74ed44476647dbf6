"""Write the package's larger test worlds as text maps into docs/maps/ (deterministic).

- ``rooms_grid_10x10.txt``: a 10 x 10 grid of 3 x 3 rooms, each joined to its right and lower
  neighbours by one door in the middle of the wall (900 room cells + 180 doors = 1,080 states).
- ``irregular_world.txt``: rooms of different sizes and shapes, with dead ends and loops: a
  binary space partition of a 41 x 61 canvas into rectangles (sides 3-11 cells), a few pairs of
  neighbours merged into one L- or T-shaped room by opening their whole shared wall, then one
  door per pair of neighbouring rooms on a random spanning tree (its leaves are the dead ends)
  plus doors on a few other neighbouring pairs (the loops). Generated from a fixed seed; kept
  out of every tuning run (docs/RESULTS.md).

Usage (from the repository root)::

    python docs/scripts/make_maps.py            # writes both maps, prints their sizes
    python docs/scripts/make_maps.py --check    # exit 1 if a written map differs
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
MAPS = ROOT / "docs" / "maps"
sys.path.insert(0, str(ROOT))

from envs.layout import GridLayout  # noqa: E402
from mlmdp_marl.experiments.layouts import rooms_grid_map  # noqa: E402


def _partition(rng, top, left, height, width, low, high, out) -> None:
    """Split the rectangle by a wall line until each part has sides <= ``high``."""
    can_rows = height >= 2 * low + 1
    can_cols = width >= 2 * low + 1
    if (height <= high and width <= high and rng.random() < 0.5) or not (can_rows or can_cols):
        out.append((top, left, height, width))
        return
    split_rows = can_rows and (not can_cols or height > width or rng.random() < 0.3)
    extent = height if split_rows else width
    cut = int(rng.integers(low, extent - low))  # the wall line's offset
    if split_rows:
        _partition(rng, top, left, cut, width, low, high, out)
        _partition(rng, top + cut + 1, left, height - cut - 1, width, low, high, out)
    else:
        _partition(rng, top, left, height, cut, low, high, out)
        _partition(rng, top, left + cut + 1, height, width - cut - 1, low, high, out)


def irregular_world(seed: int = 20261219, height: int = 41, width: int = 61) -> str:
    """The irregular world (module docstring), from ``seed``."""
    rng = np.random.default_rng(seed)
    parts: list[tuple[int, int, int, int]] = []
    _partition(rng, 0, 0, height, width, 3, 11, parts)
    label = np.full((height, width), -1, dtype=np.int64)
    for index, (top, left, h, w) in enumerate(parts):
        label[top : top + h, left : left + w] = index
    # wall cells between two parts, per pair of parts: the cells of their shared wall
    shared: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for row in range(height):
        for col in range(width):
            if label[row, col] >= 0:
                continue
            for (r0, c0), (r1, c1) in (
                ((row - 1, col), (row + 1, col)),
                ((row, col - 1), (row, col + 1)),
            ):
                if 0 <= r0 and r1 < height and 0 <= c0 and c1 < width:
                    a, b = int(label[r0, c0]), int(label[r1, c1])
                    if a >= 0 and b >= 0 and a != b:
                        shared.setdefault((min(a, b), max(a, b)), []).append((row, col))
    pairs = sorted(shared)
    grid = np.where(label >= 0, ".", "#").astype("<U1")
    # merge a few neighbouring pairs into one room (L or T shapes): open their whole wall
    room = np.arange(len(parts))

    def find(x: int) -> int:
        while room[x] != x:
            room[x] = room[room[x]]
            x = int(room[x])
        return x

    merged = 0
    for index in rng.permutation(len(pairs)):
        a, b = pairs[index]
        if merged >= len(parts) // 8:
            break
        if find(a) == find(b) or parts[a][2:] == parts[b][2:]:
            continue
        for row, col in shared[(a, b)]:
            grid[row, col] = "."
        room[find(a)] = find(b)
        merged += 1
    # doors: a random spanning tree of the rooms, then a few extra pairs (loops)
    candidates = [(a, b) for a, b in pairs if find(a) != find(b)]
    order = rng.permutation(len(candidates))
    extra = max(2, len(candidates) // 10)
    used: set[tuple[int, int]] = set()
    for index in order:
        a, b = candidates[index]
        ra, rb = find(a), find(b)
        if ra != rb:
            room[ra] = rb
            used.add((a, b))
        elif extra > 0 and (a, b) not in used:
            used.add((a, b))
            extra -= 1
    for a, b in sorted(used):
        cells = shared[(a, b)]
        row, col = cells[len(cells) // 2]
        grid[row, col] = "D"
    first = parts[0]
    grid[first[0] + first[2] // 2, first[1] + first[3] // 2] = "S"
    return "\n".join("".join(row) for row in grid)


MAKERS = {
    "rooms_grid_10x10.txt": lambda: rooms_grid_map(10, 10, 3),
    "irregular_world.txt": irregular_world,
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args(argv)
    status = 0
    for name, make in MAKERS.items():
        text = make() + "\n"
        layout = GridLayout(text)
        path = MAPS / name
        if args.check:
            same = path.exists() and path.read_text(encoding="utf-8") == text
            status |= not same
            print(f"{name}: {'same' if same else 'DIFFERS'}")
            continue
        path.write_text(text, encoding="utf-8")
        print(
            f"{name}: {layout.n_states} states, {layout.n_rooms} rooms, "
            f"{layout.rows} x {layout.cols}"
        )
    return status


if __name__ == "__main__":
    raise SystemExit(main())
