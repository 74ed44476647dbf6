"""GridLayout: parsing, indexing, rooms, moves and passive dynamics, pinned by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from envs import GridLayout
from envs.layout import MapError

# 2 rows x 8 columns (non-square). States, row-major over non-wall cells:
#   row 0:  (0,0)=0 (0,1)=1 #  (0,3)=2 (0,4)=3 #  (0,6)=4 (0,7)=5
#   row 1:  (1,0)=6 (1,1)=7 D=8 (1,3)=9 (1,4)=10 D=11 (1,6)=12 (1,7)=13
THREE_ROOMS = """
    S.#..#..
    ..D..D..
"""


def test_three_rooms_indexing_rooms_and_doors():
    layout = GridLayout(THREE_ROOMS)
    assert (layout.rows, layout.cols, layout.n_states) == (2, 8, 14)
    assert layout.n_rooms == 3
    assert layout.door_states.tolist() == [8, 11]
    assert layout.start_states.tolist() == [0]
    assert [layout.room_cells(r).tolist() for r in range(3)] == [
        [0, 1, 6, 7],
        [2, 3, 9, 10],
        [4, 5, 12, 13],
    ]
    assert [cells.tolist() for cells in layout.rooms] == [
        layout.room_cells(r).tolist() for r in range(3)
    ]
    assert [layout.room_of(s) for s in range(14)] == [0, 0, 1, 1, 2, 2, 0, 0, -1, 1, 1, -1, 2, 2]
    assert layout.state_of(1, 2) == 8
    assert layout.cell_of(9) == (1, 3)
    assert layout.cells.tolist()[2] == [0, 3]
    for state in range(layout.n_states):
        assert layout.state_of(*layout.cell_of(state)) == state


def test_move_table_and_neighbours_follow_action_order():
    layout = GridLayout(THREE_ROOMS)
    # actions: stay, up, down, left, right
    assert layout.move_table[0].tolist() == [0, 0, 6, 0, 1]  # top-left corner
    assert layout.move_table[7].tolist() == [7, 1, 7, 6, 8]  # next to the left door
    assert layout.move_table[8].tolist() == [8, 8, 8, 7, 9]  # the door
    assert layout.move_table[13].tolist() == [13, 5, 13, 12, 13]  # bottom-right corner
    assert layout.neighbours(0).tolist() == [0, 6, 1]
    assert layout.neighbours(8).tolist() == [8, 7, 9]
    assert layout.neighbours(7).tolist() == [7, 1, 6, 8]


def test_passive_dynamics_rows_by_hand():
    layout = GridLayout(THREE_ROOMS)
    passive = layout.passive_dynamics()
    assert passive.format == "csr" and passive.dtype == np.float64
    assert passive.shape == (14, 14)
    dense = passive.toarray()
    expected_corner = np.zeros(14)
    expected_corner[[0, 1, 6]] = 1 / 3
    np.testing.assert_allclose(dense[0], expected_corner, rtol=0, atol=1e-15)
    expected_beside_door = np.zeros(14)
    expected_beside_door[[1, 6, 7, 8]] = 1 / 4
    np.testing.assert_allclose(dense[7], expected_beside_door, rtol=0, atol=1e-15)
    expected_door = np.zeros(14)
    expected_door[[7, 8, 9]] = 1 / 3
    np.testing.assert_allclose(dense[8], expected_door, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dense.sum(axis=1), 1.0, rtol=0, atol=1e-15)


def test_corridor_passive_dynamics_by_hand():
    layout = GridLayout.corridor(5)
    expected = np.array(
        [
            [1 / 2, 1 / 2, 0, 0, 0],
            [1 / 3, 1 / 3, 1 / 3, 0, 0],
            [0, 1 / 3, 1 / 3, 1 / 3, 0],
            [0, 0, 1 / 3, 1 / 3, 1 / 3],
            [0, 0, 0, 1 / 2, 1 / 2],
        ]
    )
    np.testing.assert_allclose(layout.passive_dynamics().toarray(), expected, rtol=0, atol=1e-15)
    # up and down stay; left and right move
    assert layout.move_table.tolist() == [
        [0, 0, 0, 0, 1],
        [1, 1, 1, 0, 2],
        [2, 2, 2, 1, 3],
        [3, 3, 3, 2, 4],
        [4, 4, 4, 3, 4],
    ]
    assert (layout.rows, layout.cols, layout.n_rooms) == (1, 5, 1)
    assert layout.start_states.tolist() == [0]
    assert layout.door_states.size == 0


def test_paper_rooms_corridor_has_519_states():
    layout = GridLayout.from_rooms_corridor(20, 5)
    assert (layout.rows, layout.cols, layout.n_states) == (5, 119, 519)
    assert layout.n_rooms == 20
    assert layout.door_states.size == 19
    assert [layout.cell_of(int(d)) for d in layout.door_states] == [
        (2, 6 * r + 5) for r in range(19)
    ]
    assert all(layout.room_of(int(d)) == -1 for d in layout.door_states)
    assert layout.cell_of(int(layout.start_states[0])) == (2, 2)
    for room in range(20):
        cells = np.array([layout.cell_of(int(s)) for s in layout.room_cells(room)])
        assert len(cells) == 25
        assert cells[:, 1].min() == 6 * room and cells[:, 1].max() == 6 * room + 4
    dense = layout.passive_dynamics().toarray()
    centre, corner, beside_door = (
        layout.state_of(2, 2),
        layout.state_of(0, 0),
        layout.state_of(1, 4),
    )
    assert dense[centre, layout.neighbours(centre)].tolist() == [0.2] * 5
    assert dense[corner, layout.neighbours(corner)].tolist() == [1 / 3] * 3
    assert dense[beside_door, layout.neighbours(beside_door)].tolist() == [0.25] * 4
    door = layout.state_of(2, 5)
    assert layout.neighbours(door).tolist() == [door, layout.state_of(2, 4), layout.state_of(2, 6)]
    np.testing.assert_allclose(dense.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_single_room_and_even_room_size():
    assert GridLayout.from_rooms_corridor(1, 3).n_states == 9
    layout = GridLayout.from_rooms_corridor(3, 4)
    assert (layout.rows, layout.cols, layout.n_states) == (4, 14, 3 * 16 + 2)
    assert [layout.cell_of(int(d)) for d in layout.door_states] == [(2, 4), (2, 9)]


def test_passive_dynamics_is_a_copy_and_arrays_are_read_only():
    layout = GridLayout(THREE_ROOMS)
    passive = layout.passive_dynamics()
    passive.data[:] = 7.0
    assert layout.passive_dynamics().toarray()[0, 0] == pytest.approx(1 / 3)
    for array in (layout.move_table, layout.cells, layout.room_labels, layout.door_states):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1
    with pytest.raises(ValueError, match="read-only"):
        layout.room_cells(0)[0] = 5


def test_state_and_cell_errors():
    layout = GridLayout(THREE_ROOMS)
    with pytest.raises(ValueError, match=r"cell \(0, 2\) is a wall"):
        layout.state_of(0, 2)
    with pytest.raises(ValueError, match="off the map"):
        layout.state_of(2, 0)
    with pytest.raises(ValueError, match="not in 0 .. 13"):
        layout.cell_of(14)
    with pytest.raises(ValueError, match="not in 0 .. 13"):
        layout.room_of(-1)
    with pytest.raises(ValueError, match="room 3 does not exist"):
        layout.room_cells(3)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("..\n.x", r"unknown character 'x' at line 2, column 2"),
        ("...\n. .", r"unknown character ' ' at line 2, column 2"),
        ("###\n###", "no floor"),
        ("", "empty"),
        ("...\n..", r"line 2 has 2 columns but line 1 has 3"),
        ("..#..", r"line 1, column 4 \(cell \(0, 3\)\) cannot be reached"),
        ("...\n###\n#.#", r"line 3, column 2 \(cell \(2, 1\)\) cannot be reached"),
        ("..D", r"door at line 1, column 3 \(cell \(0, 2\)\) does not join two rooms"),
        ("....\n.DD.\n....", r"door at line 2, column 2 .* does not join two rooms"),
        ("...\n.D.\n...", r"door at line 2, column 2 .* does not join two rooms"),
    ],
    ids=[
        "unknown",
        "space",
        "no-floor",
        "empty",
        "ragged",
        "unreachable",
        "unreachable-below",
        "dead-end-door",
        "door-pair-in-one-room",
        "door-inside-room",
    ],
)
def test_malformed_maps_name_line_and_column(text, message):
    with pytest.raises(MapError, match=message):
        GridLayout(text)


def test_line_numbers_count_leading_blank_lines():
    with pytest.raises(MapError, match=r"line 3, column 2"):
        GridLayout("\n..\n.?\n")


def test_two_cell_door_between_rooms_is_accepted():
    layout = GridLayout("..#..\n..D..\n..D..")
    assert layout.n_rooms == 2
    assert layout.door_states.tolist() == [6, 11]
    assert layout.room_of(6) == -1


def test_from_file_and_equality(tmp_path):
    path = tmp_path / "map.txt"
    path.write_text("S.#..#..\n..D..D..\n", encoding="utf-8")
    from_file = GridLayout.from_file(path)
    assert from_file == GridLayout("S.#..#..\n..D..D..")
    assert hash(from_file) == hash(GridLayout("S.#..#..\n..D..D.."))
    assert from_file.n_states == 14
    assert "n_states=14" in repr(from_file)


def test_start_cells_in_row_major_order():
    layout = GridLayout("S..\n.#S\nS..")
    assert layout.start_states.tolist() == [0, 4, 5]


def test_bad_constructor_arguments():
    with pytest.raises(TypeError, match="str"):
        GridLayout(3)
    with pytest.raises(ValueError, match="n_states must be a positive int"):
        GridLayout.corridor(0)
    with pytest.raises(ValueError, match="room_size must be a positive int"):
        GridLayout.from_rooms_corridor(3, 2.5)


@st.composite
def random_maps(draw):
    rows = draw(st.integers(1, 6))
    cols = draw(st.integers(1, 7))
    cells = draw(st.lists(st.sampled_from("..#"), min_size=rows * cols, max_size=rows * cols))
    return "\n".join("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))


@settings(max_examples=150, deadline=None)
@given(random_maps())
def test_random_maps_give_valid_dynamics(text):
    try:
        layout = GridLayout(text)
    except MapError:
        assume(False)
        return
    passive = layout.passive_dynamics().toarray()
    np.testing.assert_allclose(passive.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    grid = np.array([list(line) for line in text.split("\n")])
    assert layout.n_states == int((grid != "#").sum())
    for state in range(layout.n_states):
        row, col = layout.cell_of(state)
        assert grid[row, col] != "#"
        neighbours = layout.neighbours(state)
        assert neighbours[0] == state
        assert set(np.flatnonzero(passive[state])) == set(neighbours.tolist())
        for action, (d_row, d_col) in enumerate([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]):
            target = layout.move_table[state, action]
            r, c = row + d_row, col + d_col
            open_cell = 0 <= r < layout.rows and 0 <= c < layout.cols and grid[r, c] != "#"
            assert target == (layout.state_of(r, c) if open_cell else state)
        for other in neighbours:  # moves are reversible
            assert state in layout.neighbours(int(other))
