"""A library's diagnostic factor filters (add_factor_filter) and the room cut of docs/issue14.md."""

from __future__ import annotations

import numpy as np
import pytest
from library_fixtures import SMALL_CONFIG, env_tables, feed, random_walk_stream, rooms_env

from mlmdp_marl.experiments.ablations import room_labels, room_support
from mlmdp_marl.online import FactorPair
from shared_library import SharedTaskLibrary


def grown_library(*rules):
    env = rooms_env(n_agents=1, n_rooms=4, room_size=3)
    P, moves, agents = env_tables(env)
    library = SharedTaskLibrary(P, moves, SMALL_CONFIG, agents=agents)
    for rule in rules:
        library.add_factor_filter(rule)
    start = int(env.unwrapped.layout.start_states[0])
    feed(library, random_walk_stream(P, agents, start, 1500, seed=5))
    return env, library


def test_a_filter_rewrites_every_growth_of_layer_0_in_order():
    seen = []

    def first(factors, model):
        seen.append(("first", factors.subtask_factor.shape, model.n_interior))
        D = np.array(factors.subtask_factor)
        D[:, 0] = 0.0  # an effect that cannot come from the model
        return FactorPair(D, factors.mixing_factor)

    def second(factors, model):
        seen.append(("second", factors.subtask_factor.shape, model.n_interior))
        assert not np.any(factors.subtask_factor[:, 0])  # after the first rule
        return factors

    _, library = grown_library(first, second)
    assert seen and [name for name, _, _ in seen[:2]] == ["first", "second"]
    assert all(shape[0] == n for _, shape, n in seen)  # the rows are the model's states
    assert not np.any(library._factors[0].subtask_factor[:, 0])
    # the layers above were built from the filtered factors: the view's layer-0 membership
    # (row-normalised D) has nothing in subtask 0
    assert not np.any(library.view().membership[0][:, 0])
    _, plain = grown_library()
    assert np.any(plain._factors[0].subtask_factor[:, 0])


def test_a_library_with_a_filter_refuses_to_save_and_a_rule_must_be_callable(tmp_path):
    _, library = grown_library(lambda factors, model: factors)
    with pytest.raises(ValueError, match="factor filters"):
        library.save(tmp_path / "library.bin")
    assert not (tmp_path / "library.bin").exists()
    with pytest.raises(TypeError, match="callable"):
        library.add_factor_filter("rooms")


def test_room_support_keeps_each_column_in_its_main_room_and_the_rooms_next_to_it():
    env, library = grown_library()
    model = library._layers[0]
    factors = library._factors[0]
    rooms = room_labels(env.unwrapped.layout)
    cut = room_support(factors, model, rooms)
    labels = rooms[model.states]
    D, C = factors.subtask_factor, cut.subtask_factor
    # the corridor's rooms are in a row: room r is next to r - 1 and r + 1
    present = sorted(set(labels.tolist()))
    mains = [max(present, key=lambda r: D[labels == r, j].sum()) for j in range(D.shape[1])]
    expected = np.array(
        [
            [D[i, j] if abs(labels[i] - mains[j]) <= 1 else 0.0 for j in range(D.shape[1])]
            for i in range(D.shape[0])
        ]
    )
    empty = ~np.any(expected > 0, axis=1)
    expected[empty] = D[empty]
    np.testing.assert_array_equal(C, expected)
    assert len(set(mains)) > 1 and np.any(C != D)  # a real cut, on more than one room
    np.testing.assert_array_equal(cut.mixing_factor, factors.mixing_factor)
