"""Batched recomposition of foragers sharing one library (mlmdp_marl.agents.batched).

* ``exact=True`` batches only the bookkeeping: it must give the unbatched run to the bit.
* The default GEMM batch changes z in its last bits only: the same seed gives the same run, in
  any order of the foragers' dict, and z after one batch agrees with each forager's own
  recomposition to rounding.
* A single forager and foragers with their own libraries are never batched.
"""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
from library_fixtures import MIXTURE, SMALL_CONFIG, rooms_env

from mlmdp_marl.agents import batched_rows
from mlmdp_marl.agents.batched import SharedRecomposition, shared_groups
from mlmdp_marl.agents.random_walker import RandomWalker
from mlmdp_marl.experiments import episodes
from mlmdp_marl.experiments.episodes import make_foragers, play_foragers
from mlmdp_marl.online import OnlineConfig

CONFIGS = {
    "weights": SMALL_CONFIG,
    "mixture": MIXTURE,
    "default": OnlineConfig(),
    "alpha-shared": OnlineConfig(
        genesis_factors=(3, 2), passive_weight=0.125, count_scope="shared"
    ),
}


def loop(
    condition, config, *, batch, steps=300, seed=5, n_agents=3, reverse=False, library="shared"
):
    """The play_foragers loop with batching ``batch`` (None, "exact" or "gemm"); a digest of
    every step (actions) and of the foragers' final state."""
    env = rooms_env(n_agents=n_agents, n_rooms=6)
    foragers, libraries = make_foragers(condition, env, seed, config=config, library=library)
    if reverse:  # the dicts in reversed insertion order
        foragers = dict(reversed(list(foragers.items())))
        libraries = dict(reversed(list(libraries.items())))
    groups = [] if batch is None else shared_groups(foragers, libraries, exact=batch == "exact")
    agents = sorted(foragers)
    order = list(reversed(agents)) if reverse else agents
    observations, _ = env.reset(seed=seed)
    actions_log = []
    batched = 0
    for step in range(1, steps + 1):
        views = {a: libraries[a].view() for a in order}
        for library, group in groups:
            batched += group.prepare(library.view(), observations, step)
        actions = {a: foragers[a].act(observations[a], views[a]) for a in order}
        observations_next, rewards, _, _, _ = env.step(actions)
        for a in order:
            experience = foragers[a].observe(
                observations[a], actions[a], rewards[a], observations_next[a], views[a]
            )
            libraries[a].record(a, experience)
        for library in {id(lib): lib for lib in libraries.values()}.values():
            library.commit()
        observations = observations_next
        actions_log.append(tuple(actions[a] for a in agents))
    state = {
        a: (
            foragers[a].rng.bit_generator.state,
            foragers[a].counts.tobytes(),
            np.asarray(foragers[a]._weights).tobytes(),
            np.asarray(foragers[a]._desirability).tobytes(),
            foragers[a].activations,
        )
        for a in agents
    }
    return actions_log, state, batched


@pytest.mark.parametrize("form", sorted(CONFIGS))
@pytest.mark.parametrize("condition", ["online", "explore", "hier"])
def test_exact_batch_is_the_unbatched_run(condition, form) -> None:
    reference = loop(condition, CONFIGS[form], batch=None)
    exact = loop(condition, CONFIGS[form], batch="exact")
    assert exact[2] > 0  # batches did happen
    assert exact[:2] == reference[:2]


@pytest.mark.parametrize("form", sorted(CONFIGS))
def test_gemm_batch_is_deterministic_in_any_dict_order(form) -> None:
    first = loop("online", CONFIGS[form], batch="gemm")
    again = loop("online", CONFIGS[form], batch="gemm")
    reverse = loop("online", CONFIGS[form], batch="gemm", reverse=True)
    assert first[2] > 0
    assert first == again
    assert first[:2] == reverse[:2]


def test_play_foragers_is_deterministic_in_any_dict_order() -> None:
    def run(reverse):
        env = rooms_env(n_agents=4, n_rooms=6)
        foragers, libraries = make_foragers("online", env, 11, config=SMALL_CONFIG)
        if reverse:
            foragers = dict(reversed(list(foragers.items())))
        result = play_foragers(env, foragers, libraries, seed=11, steps=400, checkpoints=[400])
        return result.goals_at, {a: f.counts.tobytes() for a, f in sorted(foragers.items())}

    assert run(False) == run(True)


@pytest.mark.parametrize("form", sorted(CONFIGS))
def test_one_gemm_batch_agrees_with_each_foragers_own_recomposition(form) -> None:
    """From one mid-run state: the batch and every forager's own _refresh agree to rounding."""
    env = rooms_env(n_agents=4, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 2, config=CONFIGS[form])
    play_foragers(env, foragers, libraries, seed=2, steps=250, checkpoints=[])
    view = libraries["forager_0"].view()
    states = {a: int(f._here) for a, f in foragers.items()}
    for f in foragers.values():
        f._since_refresh = view.config.higher_interval  # due
    own = copy.deepcopy(foragers)
    group = SharedRecomposition(foragers)
    assert group.prepare(view, states, step=1) == 4
    for a, f in own.items():
        f._here = states[a]
        f._refresh(view)
        batched = foragers[a]
        assert batched._version == f._version and batched._since_refresh == 0
        assert batched._frontier_scale == pytest.approx(f._frontier_scale, rel=1e-12)
        np.testing.assert_allclose(batched._weights, f._weights, rtol=1e-9, atol=0)
        np.testing.assert_allclose(batched._desirability, f._desirability, rtol=1e-9, atol=1e-300)


def test_single_and_independent_foragers_are_not_batched() -> None:
    env = rooms_env(n_agents=1)
    foragers, libraries = make_foragers("online", env, 0, config=SMALL_CONFIG)
    assert shared_groups(foragers, libraries) == []
    env = rooms_env(n_agents=3)
    foragers, libraries = make_foragers(
        "online", env, 0, config=SMALL_CONFIG, library="independent"
    )
    assert shared_groups(foragers, libraries) == []
    foragers, libraries = make_foragers(
        "online", env, 0, config=SMALL_CONFIG, library="newcomer-fresh"
    )
    groups = shared_groups(foragers, libraries)
    assert [group.agents for _, group in groups] == [("forager_0", "forager_1")]
    foragers, libraries = make_foragers("passive", env, 0, config=SMALL_CONFIG)
    assert shared_groups(foragers, libraries) == []


def test_independent_run_is_unchanged_by_batching() -> None:
    """Independent libraries: play_foragers is the plain loop (no group, no batch)."""
    reference = loop("online", SMALL_CONFIG, batch=None, library="independent", steps=200)
    batched = loop("online", SMALL_CONFIG, batch="gemm", library="independent", steps=200)
    assert batched[2] == 0
    assert batched[:2] == reference[:2]


def test_a_lone_due_forager_recomposes_itself() -> None:
    env = rooms_env(n_agents=2, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 4, config=SMALL_CONFIG)
    play_foragers(env, foragers, libraries, seed=4, steps=120, checkpoints=[])
    view = libraries["forager_0"].view()
    group = SharedRecomposition(foragers)
    states = {a: int(f._here) for a, f in foragers.items()}
    for f in foragers.values():
        f._since_refresh = 0
        f._version = view.version
    foragers["forager_1"]._since_refresh = view.config.higher_interval
    before = foragers["forager_1"]._weights.copy()
    assert group.prepare(view, states, step=1) == 0  # left to act
    assert foragers["forager_1"]._since_refresh == view.config.higher_interval
    np.testing.assert_array_equal(foragers["forager_1"]._weights, before)


def test_join_at_leaves_waiting_foragers_out() -> None:
    env = rooms_env(n_agents=3, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 4, config=SMALL_CONFIG)
    play_foragers(env, foragers, libraries, seed=4, steps=120, checkpoints=[])
    view = libraries["forager_0"].view()
    states = {a: int(f._here) for a, f in foragers.items()}
    for f in foragers.values():
        f._since_refresh = view.config.higher_interval
    group = SharedRecomposition(foragers, join_at={"forager_2": 50})
    assert group.prepare(view, states, step=10) == 2
    assert foragers["forager_2"]._since_refresh == view.config.higher_interval


def test_bad_input_raises_value_errors_naming_the_argument() -> None:
    env = rooms_env(n_agents=2)
    foragers, libraries = make_foragers("online", env, 0, config=SMALL_CONFIG)
    with pytest.raises(ValueError, match="foragers"):
        SharedRecomposition({})
    with pytest.raises(ValueError, match="foragers"):
        SharedRecomposition([foragers["forager_0"]])
    with pytest.raises(ValueError, match=r"foragers\['w'\]"):
        SharedRecomposition({"w": RandomWalker("w", 5, rng=0)})
    with pytest.raises(ValueError, match="join_at"):
        SharedRecomposition(foragers, join_at={"nobody": 3})
    with pytest.raises(ValueError, match="join_at"):
        SharedRecomposition(foragers, join_at={"forager_0": -1})
    with pytest.raises(ValueError, match="join_at"):
        SharedRecomposition(foragers, join_at={"forager_0": True})
    with pytest.raises(ValueError, match="exact"):
        SharedRecomposition(foragers, exact=1)
    group = SharedRecomposition(foragers)
    with pytest.raises(ValueError, match="view"):
        group.prepare(object(), {"forager_0": 0, "forager_1": 0}, 1)
    with pytest.raises(ValueError, match="states"):
        group.prepare(libraries["forager_0"].view(), [0, 0], 1)
    with pytest.raises(ValueError, match="step"):
        group.prepare(libraries["forager_0"].view(), {}, -1)
    with pytest.raises(ValueError, match="foragers and libraries"):
        shared_groups(foragers, [libraries["forager_0"]])


def test_bad_observations_are_left_to_act() -> None:
    """prepare skips a forager whose observation is not a state; act then raises on it."""
    env = rooms_env(n_agents=2, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 4, config=SMALL_CONFIG)
    play_foragers(env, foragers, libraries, seed=4, steps=60, checkpoints=[])
    view = libraries["forager_0"].view()
    for f in foragers.values():
        f._since_refresh = view.config.higher_interval
    group = SharedRecomposition(foragers)
    assert group.prepare(view, {"forager_0": 1.5, "forager_1": 10**9}, step=1) == 0
    with pytest.raises(TypeError):
        foragers["forager_0"].act(1.5, view)
    with pytest.raises(ValueError):
        foragers["forager_1"].act(10**9, view)


@pytest.mark.parametrize("library", ["shared", "newcomer-fresh"])
def test_play_foragers_exact_batches_are_the_unbatched_run(monkeypatch, library) -> None:
    """play_foragers with exact batches = without batches, newcomers (join_at) included."""

    def run(groups):
        monkeypatch.setattr(episodes, "shared_groups", groups)
        env = rooms_env(n_agents=4, n_rooms=6)
        foragers, libraries = make_foragers("online", env, 8, config=SMALL_CONFIG, library=library)
        result = play_foragers(
            env,
            foragers,
            libraries,
            seed=8,
            steps=500,
            checkpoints=[100, 500],
            join_at={"forager_3": 120, "forager_1": 30},
        )
        return result, {
            a: (f.counts.tobytes(), f._weights.tobytes(), f._desirability.tobytes())
            for a, f in sorted(foragers.items())
        }

    reference = run(lambda *args, **kwargs: [])
    exact = run(functools.partial(shared_groups, exact=True))
    assert exact == reference


def test_fast_exp_is_numpy_exp_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    for scale in (1.0, 300.0, 800.0, 2000.0):
        x = rng.normal(size=(8, 519)) * scale - scale / 2
        x[0, :5] = [-np.inf, np.inf, np.nan, -708.0, -745.5]
        with np.errstate(over="ignore"):
            expected = np.exp(x)
            got = batched_rows._exp(x)
        assert np.array_equal(got, expected, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(expected))
    edges = np.linspace(-760.0, -700.0, 600_001)
    assert np.array_equal(batched_rows._exp(edges), np.exp(edges))


def test_in_range_rows_is_in_range_row_by_row() -> None:
    """_in_range_rows (with exact row products) = hierarchical._in_range on each row, through
    every branch: in range, flushed, lifted (z tiny), z = 0 then lifted, z = 0 twice."""
    from mlmdp_marl.agents.hierarchical import _in_range

    rng = np.random.default_rng(1)
    n = 40
    dense = np.asfortranarray(rng.random((n, n)) ** 8 * np.exp(-rng.random((n, n)) * 600))
    frontier = rng.random(n) * 1e-3
    frontier[:20] = 0.0
    log_w = -rng.random((7, n)) * 300
    log_w[1] -= 500.0  # z tiny at its state: lifted
    log_w[2, :] = -np.inf
    log_w[2, 30:] = -800.0  # z = 0 at state 3 (its row of Z ignores 30..): lifted from the top
    log_w[3, :] = -np.inf  # nothing finite: z stays 0, near_max decides
    log_w[5] -= 1000.0
    dense[3, 30:] = 0.0
    here = np.array([0, 5, 3, 7, 9, 11, 13])
    active = np.array([True, True, True, True, False, True, True])
    near_max = np.array([-1.0, -600.0, -800.0, -5.0, 0.0, -1000.0, np.inf])

    def z_here(rows, weights, scales):
        z = np.stack(
            [dense @ w + s * frontier for w, s in zip(weights, scales.tolist(), strict=True)]
        )
        return z[np.arange(rows.size), here[rows]]

    with np.errstate(divide="ignore", over="ignore"):
        got_log, got_w, got_scale, _ = batched_rows._in_range_rows(
            log_w.copy(), z_here, here, near_max, active
        )
        for k in range(7):
            if not active[k]:
                assert np.array_equal(got_log[k], log_w[k]) and got_scale[k] == 1.0
                continue

            def solve(weights, scale):
                return dense @ weights + scale * frontier

            want_log, want_scale, _ = _in_range(log_w[k], solve, int(here[k]), near_max[k])
            assert np.array_equal(got_log[k], want_log), k
            assert np.array_equal(got_w[k], np.exp(want_log)), k
            assert got_scale[k] == want_scale, k


@pytest.mark.parametrize("shape", [(8, 519, 519), (2, 50, 50), (8, 3000, 40), (3, 700, 1)])
def test_gemm_blocks_is_the_product(shape) -> None:
    k, n, m = shape
    rng = np.random.default_rng(k + n + m)
    weights, basis = rng.random((k, n)), np.asfortranarray(rng.random((m, n)))
    got = batched_rows._gemm_blocks(weights, basis.T)
    assert got.shape == (k, m)
    np.testing.assert_allclose(got, weights @ basis.T, rtol=1e-13)


def test_view_tables_carried_over_equal_fresh_tables() -> None:
    """Tables carried from the last view give what the new view's own tables give, and carry
    only what is unchanged (rows need the same local index and neighbour tables)."""
    env = rooms_env(n_agents=3, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 3, config=SMALL_CONFIG)
    library = libraries["forager_0"]
    observations, _ = env.reset(seed=3)
    previous, carried = None, 0
    rng = np.random.default_rng(0)
    for _ in range(399):
        view = library.view()
        if previous is None or previous.view is not view:
            if previous is not None:  # act rows of the old view, as a group member fills them
                old = copy.deepcopy(foragers["forager_0"])
                old._bind(previous.view)
                old._rows = previous.rows
                for state in range(0, library.n_states, 7):
                    old._row(previous.view, state)
            tables = batched_rows.ViewTables(view, previous)
            fresh = batched_rows.ViewTables(view)
            if previous is not None and tables.rows is previous.rows:
                carried += 1
                assert np.array_equal(previous.view.local_index, view.local_index)
                new = copy.deepcopy(foragers["forager_0"])
                new._bind(view)
                for state, row in tables.rows.items():  # a carried row is the new view's row
                    want = new._row(view, state)
                    assert len(row) == len(want)
                    for got_item, want_item in zip(row, want, strict=True):
                        if isinstance(want_item, np.ndarray):
                            assert np.array_equal(got_item, want_item)
                        else:
                            assert got_item == want_item
            n = view.layers[0].n_interior if view.layers else 0
            for local in range(0, n, 3):
                assert tables.positions(local) == fresh.positions(local)
            if n:
                log_w = rng.normal(size=(4, n))
                here = rng.integers(0, n, 4)
                np.testing.assert_array_equal(
                    tables.near_max(log_w, here), fresh.near_max(log_w, here)
                )
            previous = tables
        actions = {a: f.act(observations[a], view) for a, f in foragers.items()}
        nxt, rewards, _, _, _ = env.step(actions)
        for a, f in foragers.items():
            library.record(a, f.observe(observations[a], actions[a], rewards[a], nxt[a], view))
        library.commit()
        observations = nxt
    assert carried > 0  # some views changed only the higher layers


def test_dense_rows_are_the_basis_rows_and_bounded(monkeypatch) -> None:
    env = rooms_env(n_agents=2, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 4, config=SMALL_CONFIG)
    play_foragers(env, foragers, libraries, seed=4, steps=300, checkpoints=[])
    view = libraries["forager_0"].view()
    dense = view.layers[0].dense_basis()
    tables = batched_rows.ViewTables(view)
    states = np.array([3, 0, 3, dense.shape[0] - 1])
    got = tables.dense_rows(dense, states)
    assert got.flags.c_contiguous
    assert np.array_equal(got, dense[states])
    other = np.asfortranarray(dense * 2.0)  # another basis: its own rows
    assert np.array_equal(tables.dense_rows(other, states), other[states])
    monkeypatch.setattr(batched_rows, "DENSE_ROWS", 5)
    many = np.arange(dense.shape[0]).repeat(3)
    for start in range(0, many.size, 7):
        chunk = many[start : start + 7]
        assert np.array_equal(tables.dense_rows(dense, chunk), dense[chunk])
        assert len(tables._rows_of) <= 5
