"""The library's sparse NMF refresh (issue 6): thresholded copy basis, exact sparse KL updates,
stalled layers, and no (n, n) array in the library."""

from __future__ import annotations

from collections import deque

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

import mlmdp_marl.online as online
from envs.layout import GridLayout
from mlmdp_marl.experience import Experience
from mlmdp_marl.nmf import kl_divergence
from mlmdp_marl.online import (
    CopyTarget,
    FactorPair,
    OnlineConfig,
    build_base_layer,
    copy_basis_target,
    dense_copy_basis,
    refine_factors,
)
from shared_library import SharedTaskLibrary

_FLOOR = 1e-300


def dense_kl_mu(Z: np.ndarray, factors: FactorPair, n_iterations: int) -> FactorPair:
    """The dense Lee-Seung KL updates (E21) exactly as the library ran them before issue 6."""
    D = np.array(factors.subtask_factor, dtype=np.float64)
    W = np.array(factors.mixing_factor, dtype=np.float64)
    for _ in range(n_iterations):
        ratio = Z / np.maximum(D @ W, _FLOOR)
        W *= (D.T @ ratio) / np.maximum(D.sum(axis=0)[:, None], _FLOOR)
        ratio = Z / np.maximum(D @ W, _FLOOR)
        D *= (ratio @ W.T) / np.maximum(W.sum(axis=1)[None, :], _FLOOR)
    return FactorPair(D, W)


def thresholded(Z: np.ndarray, threshold: float) -> np.ndarray:
    return np.where((Z > 0) & (Z >= threshold * Z.max(axis=0)), Z, 0.0)


def new_rooms_model():
    """Layer 0 of 8 rooms of 4 x 4 (135 states), states in a scrambled first-seen order."""
    layout = GridLayout.from_rooms_corridor(8, 4)
    order = np.random.default_rng(3).permutation(layout.n_states)
    return build_base_layer(layout.passive_dynamics(), order, OnlineConfig())


@pytest.fixture(scope="module")
def rooms_model():
    return new_rooms_model()


def random_factors(n: int, m: int, k: int, seed: int) -> FactorPair:
    rng = np.random.default_rng(seed)
    return FactorPair(rng.random((n, k)) + 0.05, rng.random((k, m)) + 0.05)


def rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


# ----------------------------------------------------------------------------- the target
@pytest.mark.parametrize("threshold", [0.0, 1e-8, 1e-4])
@pytest.mark.parametrize("block_entries", [1 << 21, 700])
def test_copy_basis_target_is_the_thresholded_dense_basis(
    threshold, block_entries, monkeypatch
) -> None:
    monkeypatch.setattr(online, "_BLOCK_ENTRIES", block_entries)  # 700: small target blocks
    model = new_rooms_model()
    target = copy_basis_target(model, threshold)
    reference = thresholded(dense_copy_basis(model), threshold)
    got = target.to_csr().toarray()
    np.testing.assert_array_equal(got > 0, reference > 0)
    np.testing.assert_allclose(got, reference, rtol=1e-13, atol=0)
    assert target.nnz == np.count_nonzero(reference)
    assert copy_basis_target(model, threshold) is target  # cached on the model
    if block_entries == 700:
        assert all((b[1] - b[0]) * (b[5] - b[4]) <= 700 for b in target.blocks)
    covered = np.concatenate([np.arange(b[2], b[3]) for b in target.blocks])
    np.testing.assert_array_equal(covered, np.arange(target.nnz))


def test_the_target_of_a_dense_higher_layer_and_of_any_matrix() -> None:
    rng = np.random.default_rng(0)
    Z = rng.random((9, 9)) ** 4
    Z[rng.random((9, 9)) < 0.3] = 0.0
    for threshold in (0.0, 1e-2):
        from_dense = online.make_target(Z, threshold)
        from_sparse = online.make_target(sp.csr_array(Z), threshold)
        np.testing.assert_array_equal(from_dense.to_csr().toarray(), thresholded(Z, threshold))
        assert from_dense.digest == from_sparse.digest
    assert isinstance(from_dense, CopyTarget) and online.make_target(from_dense) is from_dense


# ----------------------------------------------------------------------------- KL updates
@pytest.mark.parametrize("threshold", [0.0, 1e-8, 1e-4])
@pytest.mark.parametrize("k", [1, 3, 7])
def test_sparse_kl_updates_equal_dense_kl_updates_on_the_thresholded_target(
    rooms_model, threshold, k
) -> None:
    Z = thresholded(dense_copy_basis(rooms_model), threshold)
    n = Z.shape[0]
    start = random_factors(n, n, k, seed=k)
    sparse = refine_factors(copy_basis_target(rooms_model, threshold), start, 10)
    dense = dense_kl_mu(Z, start, 10)
    assert rel_diff(sparse.subtask_factor, dense.subtask_factor) < 1e-12
    assert rel_diff(sparse.mixing_factor, dense.mixing_factor) < 1e-12


def test_sparse_kl_updates_on_a_rectangular_target() -> None:
    rng = np.random.default_rng(5)
    Z = rng.random((30, 17)) ** 3
    Z[rng.random(Z.shape) < 0.4] = 0.0
    start = random_factors(30, 17, 4, seed=1)
    for target in (Z, sp.csc_array(Z)):
        sparse = refine_factors(target, start, 15)
        dense = dense_kl_mu(Z, start, 15)
        assert rel_diff(sparse.subtask_factor, dense.subtask_factor) < 1e-12
        assert rel_diff(sparse.mixing_factor, dense.mixing_factor) < 1e-12
    with pytest.raises(ValueError, match="do not fit"):
        refine_factors(Z, random_factors(17, 30, 4, seed=1), 1)


@pytest.mark.parametrize("threshold", [0.0, 1e-8])
def test_kl_history_is_non_increasing_and_is_the_kl_divergence(rooms_model, threshold) -> None:
    target = copy_basis_target(rooms_model, threshold)
    Z = target.to_csr().toarray()
    start = random_factors(Z.shape[0], Z.shape[1], 6, seed=2)
    history: list[float] = []
    fitted = refine_factors(target, start, 40, history=history)
    assert len(history) == 41
    assert history[0] == pytest.approx(
        kl_divergence(Z, start.subtask_factor, start.mixing_factor), rel=1e-11
    )
    assert history[-1] == pytest.approx(
        kl_divergence(Z, fitted.subtask_factor, fitted.mixing_factor), rel=1e-11
    )
    assert np.all(np.diff(history) <= 1e-12 * history[0])
    assert history[-1] < 0.5 * history[0]
    # the same updates without the history
    plain = refine_factors(target, start, 40)
    np.testing.assert_array_equal(plain.subtask_factor, fitted.subtask_factor)
    np.testing.assert_array_equal(plain.mixing_factor, fitted.mixing_factor)


def test_the_tolerance_stops_the_updates_once_they_stall(rooms_model) -> None:
    target = copy_basis_target(rooms_model, 1e-8)
    start = random_factors(target.shape[0], target.shape[1], 6, seed=4)
    warm = refine_factors(target, start, 300)
    history: list[float] = []
    refine_factors(target, warm, 50, tolerance=1e-3, history=history)
    assert 2 <= len(history) < 51
    assert history[-2] - history[-1] <= 1e-3 * history[-1]
    assert all(a - b > 1e-3 * b for a, b in zip(history[:-2], history[1:-1], strict=True))


# ----------------------------------------------------------------------------- the library
def bfs_order(passive: sp.csr_array, start: int) -> list[int]:
    order, queued, queue = [start], {start}, deque([start])
    while queue:
        state = queue.popleft()
        for target in passive.indices[passive.indptr[state] : passive.indptr[state + 1]]:
            if int(target) not in queued:
                queued.add(int(target))
                order.append(int(target))
                queue.append(int(target))
    return order


def reachable_arrays(root) -> list[tuple[str, tuple[int, ...]]]:
    """(path, shape) of every ndarray reachable from ``root`` (sparse matrices' parts too)."""
    found, seen, stack = [], set(), [("library", root)]
    while stack:
        path, obj = stack.pop()
        if id(obj) in seen or isinstance(obj, (str, bytes, int, float, bool, type(None))):
            continue
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            found.append((path, obj.shape))
        elif sp.issparse(obj):
            for name in ("data", "indices", "indptr", "row", "col"):
                if hasattr(obj, name):
                    stack.append((f"{path}.{name}", getattr(obj, name)))
        elif isinstance(obj, dict):
            stack.extend((f"{path}[{k!r}]", v) for k, v in obj.items())
        elif isinstance(obj, (list, tuple, set, frozenset, deque)):
            stack.extend((f"{path}[{i}]", v) for i, v in enumerate(obj))
        elif hasattr(obj, "__dict__"):
            stack.extend((f"{path}.{k}", v) for k, v in vars(obj).items())
    return found


def test_the_library_holds_no_states_squared_array_at_3000_states() -> None:
    env = rooms_env(n_agents=1, n_rooms=120, room_size=5)
    passive, moves, agents = env_tables(env)
    config = OnlineConfig(nmf_iterations=2, subtask_partition="voronoi")
    library = SharedTaskLibrary(passive, moves, config, agents=agents)
    order = bfs_order(passive, int(env.unwrapped.layout.start_states[0]))[:3000]
    for state in order:  # stays: the states in order, each a transition it can make
        library.record(agents[0], Experience(state, state, 0.0))
    library.commit()  # the base layer on 3,000 states
    version, waited = library.version, 0
    while library.version == version:  # the first NMF refresh
        library.commit()
        waited += 1
    assert waited == config.nmf_interval - 1
    view = library.view()
    n = view.layers[0].n_interior
    assert n == 3000 and library.n_subtasks(0) == 120
    arrays = reachable_arrays(library)
    assert any(path.endswith("subtask_factor") for path, _ in arrays)
    big = [(p, s) for p, s in arrays if len(s) == 2 and min(s) >= n // 2]
    assert not big, big
    largest = max(int(np.prod(s)) for _, s in arrays)
    assert largest <= 40 * n * library.n_subtasks(0)
    target = copy_basis_target(view.layers[0], config.nmf_threshold)
    per_column = np.diff(target.to_csr().tocsc().indptr)
    assert per_column.max() < 100  # bounded by the room size, not by n


def small_tables():
    return env_tables(rooms_env(n_agents=2))


def test_a_stalled_layer_is_not_refined_until_its_data_change() -> None:
    passive, moves, agents = small_tables()
    library = SharedTaskLibrary(passive, moves, SMALL_CONFIG, agents=agents)
    stream = random_walk_stream(passive, agents, 0, 400, seed=7)
    feed(library, stream)
    seen = library.n_seen
    assert seen < passive.shape[0]
    versions = []
    for _ in range(3000):  # no new experience: the refreshes converge, then stop
        library.commit()
        versions.append(library.version)
    assert versions[-1] == versions[-1000]  # the last 1,000 commits changed nothing
    before = snapshot(library)
    library.commit()
    assert_snapshots_equal(before, snapshot(library))
    # experience of the same states changes no target: still nothing refined
    again = [[(a, e) for a, e in step if library._is_seen[e.state_next]] for step in stream]
    feed(library, again)
    assert library.version == versions[-1]
    # new states change the data: rebuilt, then refined again
    D = np.array(library.view().factors[0].subtask_factor)
    feed(library, random_walk_stream(passive, agents, 0, 2500, seed=8))
    assert library.n_seen > seen and library.version > versions[-1]
    refined = library.view().factors[0].subtask_factor[: D.shape[0], : D.shape[1]]
    assert not np.allclose(refined, D, rtol=1e-6, atol=0)


def test_save_load_continue_through_stalled_refreshes(tmp_path) -> None:
    passive, moves, agents = small_tables()
    config = SMALL_CONFIG
    stream = random_walk_stream(passive, agents, 0, 2500, seed=7)
    empty = [[]] * 1500
    later = random_walk_stream(passive, agents, 3, 200, seed=9)
    full = stream + empty + later
    for stop in (420, 1200):
        straight = SharedTaskLibrary(passive, moves, config, agents=agents)
        resumed = SharedTaskLibrary(passive, moves, config, agents=agents)
        for t, step in enumerate(full):
            for library in (straight, resumed):
                feed(library, [step])
            if t == stop:
                path = tmp_path / f"lib{stop}.bin"
                resumed.save(path)
                resumed = SharedTaskLibrary.load(path, passive, moves, config)
            if t >= stop and t % 50 == 0:
                assert_snapshots_equal(snapshot(straight), snapshot(resumed), f"step {t}")
        assert_snapshots_equal(snapshot(straight), snapshot(resumed), "end")


@pytest.mark.parametrize(
    "field, value",
    [
        ("nmf_threshold", -1e-9),
        ("nmf_threshold", 1.0),
        ("nmf_tolerance", float("nan")),
        ("nmf_tolerance", True),
        ("nmf_threshold", "0"),
    ],
)
def test_invalid_nmf_settings_are_rejected(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        OnlineConfig(**{field: value})
