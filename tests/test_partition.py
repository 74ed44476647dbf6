"""subtask_partition="voronoi": partitions of the known graph, their determinism, the library
option, and the subtask-quality measures."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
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

from mlmdp_marl.experiments.subtask_quality import region_coherence, room_purity
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary
from shared_library.partition import (
    farthest_point_seeds,
    known_graph,
    match_labels,
    medoid_partition,
    partition_factors,
    quotient_graph,
    voronoi_partition,
)

VORONOI = dataclasses.replace(SMALL_CONFIG, subtask_partition="voronoi")


def _path_graph(n: int) -> sp.csr_array:
    rows = np.arange(n - 1)
    a = sp.csr_array((np.ones(n - 1), (rows, rows + 1)), shape=(n, n))
    return sp.csr_array(a + a.T)


def _grid_graph(w: int, h: int) -> sp.csr_array:
    edges = []
    for y in range(h):
        for x in range(w):
            s = y * w + x
            if x + 1 < w:
                edges.append((s, s + 1))
            if y + 1 < h:
                edges.append((s, s + w))
    r, c = np.array(edges).T
    a = sp.csr_array((np.ones(r.size), (r, c)), shape=(w * h, w * h))
    return sp.csr_array(a + a.T)


def test_farthest_points_on_a_path_start_at_an_end_and_split_it_evenly():
    graph = _path_graph(9)
    seeds = farthest_point_seeds(graph, 3, np.arange(9))
    assert seeds.tolist() == [8, 0, 4]
    labels = voronoi_partition(graph, 3, np.arange(9))
    assert sorted(np.bincount(labels).tolist()) == [3, 3, 3]


def test_voronoi_cells_are_connected_and_cover_every_node():
    graph = _grid_graph(7, 6)
    for k in (1, 2, 5, 9, 42):
        labels = voronoi_partition(graph, k, np.arange(42))
        assert set(labels.tolist()) == set(range(k))
        for cell in range(k):
            members = np.flatnonzero(labels == cell)
            sub = graph[members][:, members]
            assert connected_components(sub, directed=False)[0] == 1


def test_the_partition_does_not_depend_on_the_order_nodes_are_stored_in():
    graph = _grid_graph(6, 5)
    ids = np.arange(30)
    reference = voronoi_partition(graph, 4, ids)
    rng = np.random.default_rng(3)
    for _ in range(5):
        order = rng.permutation(30)  # a different discovery order: nodes stored permuted
        labels = voronoi_partition(graph[order][:, order], 4, ids[order])
        back = np.empty(30, dtype=np.int64)
        back[order] = labels
        # the same cells (as sets of nodes), whatever their stored order
        assert {frozenset(np.flatnonzero(back == c)) for c in range(4)} == {
            frozenset(np.flatnonzero(reference == c)) for c in range(4)
        }


def test_disconnected_known_maps_get_a_seed_per_component_first():
    graph = sp.csr_array(sp.block_diag([_path_graph(4), _path_graph(3)]))
    labels = voronoi_partition(graph, 2, np.arange(7))
    assert len(set(labels[:4])) == 1 and len(set(labels[4:])) == 1 and labels[0] != labels[4]
    assert voronoi_partition(graph, 1, np.arange(7)).tolist() == [0] * 7


def test_cells_are_named_after_the_columns_they_overlap():
    old = np.zeros((6, 2))
    old[:3, 1] = 1.0
    old[3:, 0] = 1.0
    labels = np.array([0, 0, 0, 1, 1, 1, 2, 2])
    assert match_labels(labels, old, 3).tolist() == [1, 1, 1, 0, 0, 0, 2, 2]
    factors = partition_factors(np.array([1, 0, 1]), 2, 0.1)
    np.testing.assert_array_equal(factors.subtask_factor, [[0.1, 1], [1, 0.1], [0.1, 1]])
    np.testing.assert_array_equal(factors.mixing_factor, factors.subtask_factor.T)


def test_the_quotient_graph_joins_adjacent_cells_only():
    graph = _path_graph(6)
    q = quotient_graph(graph, np.array([0, 0, 1, 1, 2, 2]), 3).toarray()
    np.testing.assert_array_equal(q, [[0, 1, 0], [1, 0, 1], [0, 1, 0]])


def test_the_config_validates_the_option():
    with pytest.raises(ValueError, match="subtask_partition"):
        OnlineConfig(subtask_partition="louvain")
    with pytest.raises(ValueError, match="partition_floor"):
        OnlineConfig(subtask_partition="voronoi", partition_floor=2.0)
    assert OnlineConfig.from_dict(OnlineConfig(subtask_partition="voronoi").to_dict()) == (
        OnlineConfig(subtask_partition="voronoi")
    )


def _library(config, agents):
    passive, moves, _ = env_tables(rooms_env(n_agents=1))
    return SharedTaskLibrary(passive, moves, config, agents=agents), passive


def test_the_library_seeds_connected_subtasks_on_the_known_map():
    library, passive = _library(VORONOI, ["a", "b"])
    feed(library, random_walk_stream(passive, ["a", "b"], 0, 300, seed=1))
    view = library.view()
    D = view.factors[0].subtask_factor
    assert D.shape[1] == library.n_subtasks(0) > 3
    graph = known_graph(passive, view.layers[0].states)
    assert region_coherence(D, graph).mean() > 0.8
    assert view.factors[1].n_subtasks == library.n_subtasks(1)


def test_the_subtasks_do_not_depend_on_who_found_which_state_first():
    """Two foragers' records given under swapped names: the same states become known, so the
    same partition (as sets of states) seeds the factors."""
    passive, moves, _ = env_tables(rooms_env(n_agents=1))
    stream = random_walk_stream(passive, ["a", "b"], 0, 120, seed=4)
    swapped = [[("b" if g == "a" else "a", e) for g, e in step] for step in stream]
    cells = []
    for records in (stream, swapped):
        library = SharedTaskLibrary(passive, moves, VORONOI, agents=["a", "b"])
        feed(library, records)
        states = np.asarray(library.view().layers[0].states)
        labels = library._partition[0]
        cells.append({frozenset(states[labels == c].tolist()) for c in set(labels.tolist())})
    assert cells[0] == cells[1]


def test_with_the_option_a_library_still_round_trips_bit_for_bit(tmp_path):
    library, passive = _library(VORONOI, ["a", "b"])
    stream = random_walk_stream(passive, ["a", "b"], 0, 160, seed=2)
    feed(library, stream[:90])
    library.save(tmp_path / "lib.bin")
    resumed = SharedTaskLibrary.load(tmp_path / "lib.bin")
    for step in stream[90:]:
        feed(library, [step])
        feed(resumed, [step])
    assert_snapshots_equal(snapshot(library), snapshot(resumed), "resumed")


def test_region_coherence_and_room_purity_by_hand():
    graph = _path_graph(6)
    compact = np.array([[1, 0], [1, 0], [1, 0], [0, 1], [0, 1], [0, 1.0]])
    np.testing.assert_allclose(region_coherence(compact, graph), [1, 1])
    # subtask 0's region is {0, 1} and {4, 5}: two pieces of half its mass each
    scattered = np.array([[1, 0], [1, 0], [0, 1], [0, 1], [1, 0], [1, 0.0]])
    np.testing.assert_allclose(region_coherence(scattered, graph), [0.5, 1])
    # mass outside the region counts against it
    diffuse = compact + np.array([0, 0, 0, 0, 0, 1.0])[:, None] * [0.5, 0]
    np.testing.assert_allclose(region_coherence(diffuse, graph)[0], 3 / 3.5)
    rooms = np.array([0, 0, -1, 1, 1, 1])
    np.testing.assert_allclose(room_purity(compact, rooms), [2 / 3, 1])
    np.testing.assert_allclose(room_purity(scattered, rooms), [0.5, 2 / 3 * 0 + 0.5])


def test_medoid_cells_are_connected_and_follow_the_doors_of_a_corridor_of_rooms():
    from mlmdp_marl.experiments.episodes import make_env

    env = make_env(n_agents=1, max_cycles=10, n_rooms=6, room_size=5)
    base = env.unwrapped
    n = base.layout.n_states
    graph = known_graph(base.passive_dynamics(), np.arange(n))
    rooms = np.array([base.layout.room_of(s) for s in range(n)])
    purity = {}
    for name, cells in (("voronoi", voronoi_partition), ("medoids", medoid_partition)):
        labels = cells(graph, 6, np.arange(n))
        for cell in range(6):
            members = np.flatnonzero(labels == cell)
            assert connected_components(graph[members][:, members], directed=False)[0] == 1
        D = np.eye(6)[labels]
        purity[name] = room_purity(D, rooms).mean()
    assert purity["medoids"] >= purity["voronoi"]
    assert purity["medoids"] > 0.9


@pytest.mark.parametrize("rule", ["voronoi", "medoids"])
def test_one_forager_grows_the_same_library_under_any_forager_name(rule):
    config = dataclasses.replace(SMALL_CONFIG, subtask_partition=rule)
    passive, moves, _ = env_tables(rooms_env(n_agents=1))
    stream = random_walk_stream(passive, ["a"], 0, 150, seed=5)
    snaps = []
    for name in ("a", "z"):
        library = SharedTaskLibrary(passive, moves, config, agents=[name])
        feed(library, [[(name, e) for _, e in step] for step in stream])
        snap = snapshot(library)
        snap.pop("agents"), snap.pop("creators"), snap.pop("users")
        snaps.append(snap)
    assert_snapshots_equal(snaps[0], snaps[1], rule)


def test_fig4_subtask_partition_reaches_the_lmdp_libraries_only(tmp_path):
    """``reproduce fig4 --subtask-partition RULE``: the LMDP conditions' libraries use RULE (the
    run specs, from which every worker builds its library, when it is not the default, and the
    manifest's resolved configs), the others are unchanged."""
    from mlmdp_marl.experiments import cli
    from mlmdp_marl.experiments.results import read_results

    default = OnlineConfig().subtask_partition
    other = "none" if default != "none" else "voronoi"
    argv = ["reproduce", "fig4", "--quick", "--runs", "1", "--rooms", "4", "--steps", "600"]
    argv += ["--conditions", "hier-weights,random", "--no-progress", "--backend", "serial"]
    out = tmp_path / "other"
    assert cli.main([*argv, "--subtask-partition", other, "--out", str(out)]) == 0
    manifest = read_results(out)[1]
    conditions = manifest["config"]["conditions"]
    assert conditions["hier-weights"]["config"]["subtask_partition"] == other
    assert "subtask_partition" not in conditions["random"]["config"]
    resolved = manifest["config"]["resolved_configs"]
    assert resolved["hier-weights"]["library"]["subtask_partition"] == other
    plain = tmp_path / "default"
    assert cli.main([*argv, "--out", str(plain)]) == 0
    resolved = read_results(plain)[1]["config"]["resolved_configs"]
    assert resolved["hier-weights"]["library"]["subtask_partition"] == default


def test_hop_distances_equal_scipy_breadth_first_distances_on_random_graphs():
    """The compiled breadth-first distances against scipy's unweighted shortest paths (the
    graph read as undirected), including unreached nodes."""
    from scipy.sparse.csgraph import shortest_path

    from shared_library.partition import hop_distances

    rng = np.random.default_rng(7)
    for n in (1, 2, 9, 40):
        dense = (rng.random((n, n)) < 3.0 / max(n, 1)).astype(np.int8)  # directed, sparse
        np.fill_diagonal(dense, 0)
        graph = sp.csr_array(dense)
        sources = rng.choice(n, size=min(n, 5), replace=False)
        want = shortest_path(graph, method="D", unweighted=True, directed=False, indices=sources)
        np.testing.assert_array_equal(hop_distances(graph, sources), want)
