"""subtask_partition="communities": constant Potts model cells of the known map, and the
library option that births one layer-0 subtask per cell."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from library_fixtures import (
    SMALL_CONFIG,
    assert_snapshots_equal,
    env_tables,
    feed,
    random_walk_stream,
    rooms_env,
    snapshot,
)
from scipy.sparse.csgraph import connected_components

from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary
from shared_library.partition import community_labels, community_partition, known_graph

COMMUNITIES = dataclasses.replace(SMALL_CONFIG, subtask_partition="communities")


def _graph(n: int, edges) -> sp.csr_array:
    if not edges:
        return sp.csr_array((n, n))
    r, c = np.array(edges).T
    a = sp.csr_array((np.ones(r.size), (r, c)), shape=(n, n))
    return sp.csr_array((a + a.T) > 0, dtype=np.float64)


def _grid_edges(w: int, h: int, offset: int = 0) -> list[tuple[int, int]]:
    edges = []
    for y in range(h):
        for x in range(w):
            s = offset + y * w + x
            if x + 1 < w:
                edges.append((s, s + 1))
            if y + 1 < h:
                edges.append((s, s + w))
    return edges


def _clique_edges(nodes) -> list[tuple[int, int]]:
    nodes = list(nodes)
    return [(a, b) for i, a in enumerate(nodes) for b in nodes[i + 1 :]]


def _score(graph: sp.csr_array, labels: np.ndarray, resolution: float) -> float:
    """The constant Potts model's score, recomputed: edges inside cells - resolution x pairs."""
    coo = sp.coo_array(sp.triu(graph, k=1))
    inside = float(coo.data[labels[coo.row] == labels[coo.col]].sum())
    sizes = np.bincount(labels).astype(float)
    return inside - resolution * float((sizes * (sizes - 1) / 2).sum())


def _connected(graph: sp.csr_array, members: np.ndarray) -> bool:
    return connected_components(graph[members][:, members], directed=False)[0] == 1


def test_two_cliques_part_exactly_where_the_docstring_says():
    """Cliques of a = 4 and b = 5 nodes joined by e = 2 edges: apart iff e < gamma a b (0.1)."""
    edges = _clique_edges(range(4)) + _clique_edges(range(4, 9)) + [(0, 4), (1, 5)]
    graph = _graph(9, edges)
    together = community_labels(graph, np.arange(9), 0.09)
    apart = community_labels(graph, np.arange(9), 0.11)
    assert together.tolist() == [0] * 9
    assert apart.tolist() == [0] * 4 + [1] * 5


@pytest.mark.parametrize(("side", "whole"), [(5, True), (12, False)])
def test_an_open_square_stays_whole_up_to_the_stated_size(side, whole):
    """L^3 <= 4 / gamma (200 at gamma 0.02): a 5 x 5 square is one cell, a 12 x 12 one is cut
    into connected pieces."""
    graph = _graph(side * side, _grid_edges(side, side))
    labels = community_labels(graph, np.arange(side * side), 0.02)
    assert (labels.max() == 0) == whole
    for cell in range(labels.max() + 1):
        assert _connected(graph, np.flatnonzero(labels == cell))


def test_the_rooms_of_a_corridor_are_its_communities():
    from mlmdp_marl.experiments.episodes import make_env

    env = make_env(n_agents=1, max_cycles=10, n_rooms=6, room_size=5)
    base = env.unwrapped
    n = base.layout.n_states
    rooms = np.array([base.layout.room_of(s) for s in range(n)])
    graph = known_graph(base.passive_dynamics(), np.arange(n))
    labels = community_labels(graph, np.arange(n), 0.02)
    assert labels.max() + 1 == 6
    for room in range(6):  # every room's states in one cell of their own (doors join one)
        assert np.unique(labels[rooms == room]).size == 1
    assert np.unique(labels[rooms >= 0]).size == 6


@st.composite
def _random_graphs(draw):
    """A grid with random walls, or a random sparse graph, with random ids."""
    n = draw(st.integers(2, 40))
    if draw(st.booleans()):
        w = draw(st.integers(1, 8))
        h = max(1, n // w)
        n = w * h
        edges = [e for e in _grid_edges(w, h) if draw(st.floats(0, 1)) < 0.8]
    else:
        pairs = draw(
            st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=3 * n)
        )
        edges = [(a, b) for a, b in pairs if a != b]
    ids = np.array(draw(st.permutations(range(n))), dtype=np.int64) * 3 + 7
    resolution = draw(st.sampled_from([0.005, 0.02, 0.1, 0.5]))
    return _graph(n, edges), ids, resolution


def test_a_node_leaves_the_community_named_after_it_when_it_does_not_fit():
    """Node 0 hangs on a 5-clique by one edge and starts in the clique's community, which is
    named after it: staying costs 1 - 0.5 x 5 < 0, alone costs 0, so it must leave (under a
    free name) though the community keeps its name; the clique stays whole."""
    from shared_library.partition import _potts_moves

    graph = _graph(6, [(0, 1), *_clique_edges(range(1, 6))])
    label = np.zeros(6, dtype=np.int64)
    order = np.arange(6, dtype=np.int64)
    _potts_moves(
        graph.indptr.astype(np.int64),
        graph.indices.astype(np.int64),
        graph.data,
        np.ones(6),
        order,
        order,
        0.5,
        label,
    )
    assert label[0] not in set(label[1:].tolist()) and len(set(label[1:].tolist())) == 1
    _, cells = np.unique(label, return_inverse=True)
    assert _score(graph, cells, 0.5) > _score(graph, np.zeros(6, dtype=np.int64), 0.5)


@settings(max_examples=60, deadline=None)
@given(_random_graphs())
def test_cells_are_connected_local_optima_and_a_function_of_the_graph(case):
    graph, ids, resolution = case
    n = graph.shape[0]
    labels = community_labels(graph, ids, resolution)
    assert labels.shape == (n,) and labels.min() == 0
    assert np.unique(labels).size == labels.max() + 1
    for cell in range(labels.max() + 1):
        assert _connected(graph, np.flatnonzero(labels == cell))
    # numbered by their smallest id
    firsts = [ids[labels == cell].min() for cell in range(labels.max() + 1)]
    assert firsts == sorted(firsts)
    # no single node's move (to a neighbour's cell, or alone) raises the recomputed score
    best = _score(graph, labels, resolution)
    for node in range(n):
        targets = set(labels[graph.indices[graph.indptr[node] : graph.indptr[node + 1]]])
        for target in targets | {labels.max() + 1}:
            moved = labels.copy()
            moved[node] = target
            _, moved = np.unique(moved, return_inverse=True)
            assert _score(graph, moved, resolution) <= best + 1e-9
    # stored in another order (ids carried along), the same cells
    perm = np.random.default_rng(n).permutation(n)
    again = community_labels(sp.csr_array(graph[perm][:, perm]), ids[perm], resolution)
    np.testing.assert_array_equal(again, labels[perm])


@pytest.mark.parametrize("change", [-3, -1, 0, 2, 5])
def test_the_partition_has_exactly_k_connected_cells(change):
    edges = []
    for room in range(6):  # six 3 x 3 rooms in a row, one door edge between neighbours
        edges += _grid_edges(3, 3, offset=9 * room)
        if room:
            edges.append((9 * room - 7, 9 * room + 3))
    graph = _graph(54, edges)
    ids = np.arange(54)
    k = 6 + change
    labels = community_partition(graph, k, ids, 0.02)
    assert sorted(np.unique(labels)) == list(range(k))
    for cell in range(k):
        assert _connected(graph, np.flatnonzero(labels == cell))
    if change == 0:
        np.testing.assert_array_equal(labels, np.repeat(np.arange(6), 9))


def test_the_config_validates_the_resolution():
    for bad in (0.0, -1.0, float("inf"), True, "0.02"):
        with pytest.raises(ValueError, match="partition_resolution"):
            OnlineConfig(partition_resolution=bad)
    config = OnlineConfig(subtask_partition="communities", partition_resolution=0.05)
    assert OnlineConfig.from_dict(config.to_dict()) == config


def _fed(config, stream, agents):
    passive, moves, _ = env_tables(rooms_env(n_agents=1))
    library = SharedTaskLibrary(passive, moves, config, agents=agents)
    feed(library, stream)
    return library, passive


def test_one_layer_0_subtask_per_community_of_the_known_map():
    passive, _, _ = env_tables(rooms_env(n_agents=1))
    stream = random_walk_stream(passive, ["a", "b"], 0, 400, seed=3)
    library, passive = _fed(COMMUNITIES, stream, ["a", "b"])
    view = library.view()
    states = np.asarray(view.layers[0].states)
    cells = community_labels(known_graph(passive, states), states, COMMUNITIES.partition_resolution)
    assert library.n_subtasks(0) == cells.max() + 1 == view.factors[0].n_subtasks
    # the genesis rule still holds above: a layer-1 subtask per k^1 layer-0 births
    assert library.n_subtasks(1) == library.n_subtasks(0) // COMMUNITIES.genesis_factors[1]
    creators = library._provenance.creators[0]
    assert len(creators) == library.n_subtasks(0) and set(creators) <= {"a", "b"}


def test_the_subtasks_do_not_depend_on_who_found_which_state_first():
    passive, _, _ = env_tables(rooms_env(n_agents=1))
    stream = random_walk_stream(passive, ["a", "b"], 0, 200, seed=4)
    swapped = [[("b" if g == "a" else "a", e) for g, e in step] for step in stream]
    cells = []
    for records in (stream, swapped):
        library, _ = _fed(COMMUNITIES, records, ["a", "b"])
        states = np.asarray(library.view().layers[0].states)
        labels = library._partition[0]
        cells.append({frozenset(states[labels == c].tolist()) for c in set(labels.tolist())})
    assert cells[0] == cells[1]


def test_a_library_with_communities_round_trips_bit_for_bit(tmp_path):
    passive, _, _ = env_tables(rooms_env(n_agents=1))
    stream = random_walk_stream(passive, ["a", "b"], 0, 200, seed=2)
    library, _ = _fed(COMMUNITIES, stream[:70], ["a", "b"])
    library.save(tmp_path / "lib.bin")
    resumed = SharedTaskLibrary.load(tmp_path / "lib.bin")
    assert resumed._birth.to_state() == library._birth.to_state()
    assert resumed._birth.to_state()["cell_found"]  # each state's first finder is kept
    for step in stream[70:]:
        feed(library, [step])
        feed(resumed, [step])
    assert_snapshots_equal(snapshot(library), snapshot(resumed), "resumed")


def test_a_map_only_member_is_never_credited_with_a_subtask(tmp_path):
    """Only a map-only member records: the cells' subtasks go to the full member (the first),
    never to the map-only one, and the checkpoint loads (its creators must be full members)."""
    passive, moves, _ = env_tables(rooms_env(n_agents=1))
    config = dataclasses.replace(COMMUNITIES, birth_scope="visits")
    library = SharedTaskLibrary(passive, moves, config, agents=["b"])
    library.join("a", map_only=True)
    feed(library, random_walk_stream(passive, ["a"], 0, 60, seed=1))
    assert library.n_subtasks(0) >= 1
    assert set(library._provenance.creators[0]) == {"b"}
    library.save(tmp_path / "lib.bin")
    assert SharedTaskLibrary.load(tmp_path / "lib.bin").n_subtasks(0) == library.n_subtasks(0)


def test_a_checkpoint_with_more_community_subtasks_than_cells_is_refused(tmp_path):
    """Community cells are born at a build, just before layer 0's factors grow: a file whose
    subtask count exceeds D0's columns (edited, re-checksummed) is refused, naming the field."""
    from test_checkpoint_validation import edited_checkpoint

    passive, _, _ = env_tables(rooms_env(n_agents=1))
    library, _ = _fed(COMMUNITIES, random_walk_stream(passive, ["a"], 0, 200, seed=2), ["a"])
    path, bad = tmp_path / "lib.bin", tmp_path / "bad.bin"
    library.save(path)
    assert SharedTaskLibrary.load(path).n_subtasks(0) == library.n_subtasks(0)

    def inflate(header, arrays):
        header["subtask_counts"][0] += 2
        header["creators"][0] += ["a", "a"]
        header["users"].extend([["a"], ["a"]])
        if len(header["subtask_counts"]) > 1:  # keep the genesis rule above consistent
            k1 = COMMUNITIES.genesis_factors[1]
            total = header["subtask_counts"][0]
            header["subtask_counts"][1], header["genesis_counter"][1] = divmod(total, k1)
            header["creators"][1] = (header["creators"][1] + ["a"] * k1)[: total // k1]

    edited_checkpoint(path, bad, inflate)
    with pytest.raises(ValueError, match=r"subtask_counts\[0\]"):
        SharedTaskLibrary.load(bad)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda g: community_labels(g, np.arange(4), 0.0), "resolution must be"),
        (lambda g: community_labels(g, np.arange(4), float("nan")), "resolution must be"),
        (lambda g: community_labels(g, np.arange(3), 0.02), r"ids must have one entry"),
        (lambda g: community_partition(g, 0, np.arange(4), 0.02), "k must be an integer >= 1"),
        (lambda g: community_partition(g, 2.5, np.arange(4), 0.02), "k must be an integer >= 1"),
    ],
)
def test_bad_arguments_are_refused_naming_what_was_expected(call, match):
    graph = _graph(4, [(0, 1), (1, 2), (2, 3)])
    before = graph.copy()
    with pytest.raises(ValueError, match=match):
        call(graph)
    assert (graph != before).nnz == 0  # the graph is left as it was


def test_a_checkpoint_naming_an_unknown_cell_finder_is_refused(tmp_path):
    from test_checkpoint_validation import edited_checkpoint

    passive, _, _ = env_tables(rooms_env(n_agents=1))
    library, _ = _fed(COMMUNITIES, random_walk_stream(passive, ["a"], 0, 80, seed=3), ["a"])
    path, bad = tmp_path / "lib.bin", tmp_path / "bad.bin"
    library.save(path)

    def rename(header, arrays):
        header["cell_found"][0][1] = "stranger"

    edited_checkpoint(path, bad, rename)
    with pytest.raises(ValueError, match="cell_found.*stranger"):
        SharedTaskLibrary.load(bad)
