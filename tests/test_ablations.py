"""reveal_map: the learned-versus-known-map ablation of issue 5."""

from __future__ import annotations

import numpy as np
import pytest

from envs import rooms_foraging_v0
from mlmdp_marl.experience import Experience
from mlmdp_marl.experiments.ablations import CARTOGRAPHER, reveal_map, room_labels
from mlmdp_marl.experiments.episodes import library_for
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary


def _library(n_rooms: int = 4) -> tuple[SharedTaskLibrary, object]:
    env = rooms_foraging_v0.parallel_env(n_rooms=n_rooms, max_cycles=100)
    library = library_for(env, OnlineConfig())
    return library, env.unwrapped.layout


def test_reveal_map_models_every_state_with_distinct_subtasks():
    library, layout = _library()
    reveal_map(library, layout)
    assert library.n_seen == layout.n_states
    k0 = OnlineConfig().genesis_factors[0]
    assert library.n_subtasks(0) == layout.n_states // k0
    assert set(library.subtask_creators(0)) == {CARTOGRAPHER}
    view = library.view()
    assert view.layers[0].n_interior == layout.n_states
    D = np.asarray(library._factors[0].subtask_factor)
    # one batch per genesis: the columns were refined apart, none is a copy of another
    gaps = [np.abs(D[:, i] - D[:, j]).max() for i in range(D.shape[1]) for j in range(i)]
    assert min(gaps) > 1e-3 * D.max()


def test_reveal_map_is_deterministic():
    a, layout = _library()
    b, _ = _library()
    reveal_map(a, layout)
    reveal_map(b, layout)
    np.testing.assert_array_equal(a._factors[0].subtask_factor, b._factors[0].subtask_factor)


def test_reveal_map_needs_an_empty_library_and_the_same_layout():
    library, layout = _library()
    library.join("forager_x")
    library.record("forager_x", Experience(0, 0))
    library.commit()
    with pytest.raises(ValueError, match="empty library"):
        reveal_map(library, layout)
    other, _ = _library()
    _, bigger = _library(n_rooms=6)
    with pytest.raises(ValueError, match="states"):
        reveal_map(other, bigger)


# ------------------------------------------------------------------ given rooms (subtask_rooms)
def _rooms_library(tmp_rooms=None):
    env = rooms_foraging_v0.parallel_env(n_rooms=4, max_cycles=100)
    layout = env.unwrapped.layout
    labels = room_labels(layout) if tmp_rooms is None else tmp_rooms
    library = SharedTaskLibrary(
        env.unwrapped.passive_dynamics(),
        layout.move_table,
        OnlineConfig(),
        agents=["forager_0"],
        subtask_rooms=labels,
    )
    return library, layout, labels


def test_room_labels_put_every_door_in_the_room_on_its_left():
    env = rooms_foraging_v0.parallel_env(n_rooms=4, max_cycles=100)
    layout = env.unwrapped.layout
    labels = room_labels(layout)
    assert labels.min() >= 0 and set(labels.tolist()) == set(range(layout.n_rooms))
    for door in np.flatnonzero(np.asarray(layout.room_labels) < 0):
        row, col = layout.cell_of(int(door))
        left = int(layout.state_grid[row, col - 1])
        assert labels[door] == layout.room_of(left)


def test_given_rooms_are_born_with_their_first_state_and_never_refined():
    library, layout, labels = _rooms_library()
    order = []
    state = int(layout.start_states[0])
    rng = np.random.default_rng(0)
    for _ in range(3000):
        nxt = int(layout.move_table[state, rng.integers(5)])
        library.record("forager_0", Experience(state, nxt))
        library.commit()
        for s in (state, nxt):
            if labels[s] not in order:
                order.append(int(labels[s]))
        state = nxt
    assert library.n_subtasks(0) == len(order)
    D = np.asarray(library.view().factors[0].subtask_factor)
    modelled = np.asarray(library.view().layers[0].states)
    expected = np.zeros_like(D)
    expected[np.arange(modelled.size), [order.index(int(labels[s])) for s in modelled]] = 1.0
    np.testing.assert_array_equal(D, expected)  # the membership, untouched by the NMF


def test_given_rooms_survive_save_and_load(tmp_path):
    library, layout, labels = _rooms_library()
    reveal_map(library, layout)
    path = tmp_path / "rooms.lib"
    library.save(path)
    env = rooms_foraging_v0.parallel_env(n_rooms=4, max_cycles=100)
    passive = env.unwrapped.passive_dynamics()
    loaded = SharedTaskLibrary.load(path, passive, layout.move_table, subtask_rooms=labels)
    np.testing.assert_array_equal(
        loaded.view().factors[0].subtask_factor, library.view().factors[0].subtask_factor
    )
    with pytest.raises(ValueError, match="subtask_rooms"):
        SharedTaskLibrary.load(path, passive, layout.move_table)
    with pytest.raises(ValueError, match="subtask_rooms"):
        SharedTaskLibrary.load(path, passive, layout.move_table, subtask_rooms=labels[::-1].copy())


@pytest.mark.parametrize(
    "bad", [np.zeros(3, dtype=np.int64), np.full(104, -1), np.zeros(104, dtype=float)]
)
def test_given_rooms_must_be_labels_of_every_state(bad):
    env = rooms_foraging_v0.parallel_env(n_rooms=4, max_cycles=100)
    layout = env.unwrapped.layout
    bad = bad if bad.size != 104 else np.resize(bad, layout.n_states)
    with pytest.raises(ValueError, match="subtask_rooms"):
        SharedTaskLibrary(env.unwrapped.passive_dynamics(), layout.move_table, subtask_rooms=bad)
