"""The worlds in docs/maps/ parse, have the structure their generator promises, and are what
``docs/scripts/make_maps.py`` writes (so the committed maps cannot drift from their recipe)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.sparse import csgraph

from envs.layout import GridLayout

ROOT = Path(__file__).resolve().parents[1]
MAPS = ROOT / "docs" / "maps"


def _room_graph(layout: GridLayout) -> np.ndarray:
    """Adjacency (n_rooms, n_rooms) of rooms joined through a door."""
    graph = np.zeros((layout.n_rooms, layout.n_rooms), dtype=int)
    for door in layout.door_states:
        rooms = {int(layout.room_of(int(s))) for s in layout.neighbours(int(door))} - {-1}
        for a in rooms:
            for b in rooms:
                if a != b:
                    graph[a, b] = 1
    return graph


def test_the_committed_maps_are_what_the_generator_writes() -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "scripts" / "make_maps.py"), "--check"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_grid_10x10_is_100_rooms_of_9_cells_in_a_grid() -> None:
    layout = GridLayout.from_file(MAPS / "rooms_grid_10x10.txt")
    assert layout.n_rooms == 100
    assert {room.size for room in layout.rooms} == {9}
    assert layout.door_states.size == 2 * 10 * 9
    degrees = _room_graph(layout).sum(axis=1)
    assert sorted(set(degrees.tolist())) == [2, 3, 4]


def test_irregular_world_has_varied_rooms_dead_ends_and_loops() -> None:
    layout = GridLayout.from_file(MAPS / "irregular_world.txt")
    sizes = np.array([room.size for room in layout.rooms])
    assert sizes.min() < 20 < 60 < sizes.max()  # small, middling and large rooms
    graph = _room_graph(layout)
    n_components, _ = csgraph.connected_components(graph)
    assert n_components == 1
    degrees = graph.sum(axis=1)
    assert (degrees == 1).sum() >= 5  # dead-end rooms
    n_edges = graph.sum() // 2
    assert n_edges > layout.n_rooms - 1  # more doors than a tree: loops
    # shapes: some rooms are not rectangles (their cells do not fill their bounding box)
    not_rectangles = 0
    for room in layout.rooms:
        cells = np.array([layout.cell_of(int(s)) for s in room])
        box = np.ptp(cells[:, 0]) + 1, np.ptp(cells[:, 1]) + 1
        not_rectangles += box[0] * box[1] != room.size
    assert not_rectangles >= 3
