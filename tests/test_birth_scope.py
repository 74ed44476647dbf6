"""``birth_scope``: whose k^0 discoveries make a layer-0 subtask, and where it is seeded.

With "forager" each forager's own k^0 new states make a subtask, seeded (x ``birth_boost``) on
exactly those states; with one forager that is the library's rule, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from library_fixtures import (
    assert_snapshots_equal,
    env_tables,
    feed,
    random_walk_stream,
    rooms_env,
    snapshot,
)

from mlmdp_marl.experience import Experience
from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
from mlmdp_marl.online import FactorPair, OnlineConfig, grow_factors
from shared_library import SharedTaskLibrary


def _run(config: OnlineConfig, n_agents: int, steps: int, seed: int = 3):
    env = make_env(n_agents=n_agents, max_cycles=steps, n_rooms=6)
    foragers, libraries = make_foragers("online", env, seed, config=config, library="shared")
    result = play_foragers(env, foragers, libraries, seed=seed, steps=steps, checkpoints=[steps])
    return result, next(iter(libraries.values()))


@pytest.mark.parametrize("scope", ["creator", "creator_block", "forager"])
def test_one_forager_gets_the_same_run_bit_for_bit(scope):
    by_library, library_a = _run(OnlineConfig(birth_scope="library"), 1, 1500)
    by_scope, library_b = _run(OnlineConfig(birth_scope=scope), 1, 1500)
    assert library_a.n_subtasks(0) >= 4
    assert by_library.goals_at == by_scope.goals_at
    assert_snapshots_equal(snapshot(library_a), snapshot(library_b))


def _two_explorers(config: OnlineConfig):
    """Foragers a and b discover two disjoint sets of states, interleaved one by one."""
    passive, moves, _ = env_tables(rooms_env(n_agents=2))
    library = SharedTaskLibrary(passive, moves, config, agents=["a", "b"])
    n = passive.shape[0]
    left, right = list(range(0, 12)), list(range(n - 12, n))
    for k in range(11):  # stays (a transition every state can make), two at the first step
        for state in left[: k + 2] if k == 0 else left[k + 1 : k + 2]:
            library.record("a", Experience(state, state, 0.0))
        for state in right[: k + 2] if k == 0 else right[k + 1 : k + 2]:
            library.record("b", Experience(state, state, 0.0))
        library.commit()
    return library, left, right


def test_forager_scope_seeds_each_subtask_on_its_creators_discoveries():
    config = OnlineConfig(
        genesis_factors=(6, 2), birth_scope="forager", refresh_interval=1, subtask_partition="none"
    )
    library, left, right = _two_explorers(config)
    # 12 states each: two subtasks per forager, a's first born from a's states 0..5
    assert library.n_subtasks(0) == 4
    assert sorted(library.subtask_creators(0)) == ["a", "a", "b", "b"]
    states = np.asarray(library.view().layers[0].states)
    D = library.view().factors[0].subtask_factor
    for j, creator in enumerate(library.subtask_creators(0)):
        column = D[:, j]
        boosted = set(states[column == column.max()].tolist())
        own = left if creator == "a" else right
        assert boosted <= set(own), f"subtask {j} seeded outside {creator}'s discoveries"
        assert len(boosted) == 6


def test_creator_scope_keeps_the_library_births_and_seeds_on_the_creator():
    config = OnlineConfig(
        genesis_factors=(6, 2), birth_scope="creator", refresh_interval=1, subtask_partition="none"
    )
    library, left, right = _two_explorers(config)
    # discovery order L0 L1 R0 R1 L2 R2 L3 R3 ... (a commits before b): 4 subtasks as with
    # "library", each completed by one of b's states (the 6th, 12th, 18th and 24th discovery)
    assert library.n_subtasks(0) == 4
    assert library.subtask_creators(0) == ("b", "b", "b", "b")
    blocks = [right[:3]] + [right[3 * (j - 1) : 3 * (j - 1) + 6] for j in (1, 2, 3)]
    assert library._birth.birth_states == blocks  # b's last (up to) 6 discoveries at each birth
    states = np.asarray(library.view().layers[0].states)
    column = library.view().factors[0].subtask_factor[:, 0]
    assert set(states[column == column.max()].tolist()) == set(right[:3])  # seeded there


def test_creator_block_scope_seeds_on_the_creators_share_of_the_block():
    config = OnlineConfig(
        genesis_factors=(6, 2),
        birth_scope="creator_block",
        refresh_interval=1,
        subtask_partition="none",
    )
    library, left, right = _two_explorers(config)
    # blocks (L0 L1 R0 R1 L2 R2) (L3 R3 L4 R4 L5 R5) ...: each completed by b, b's share seeded
    assert library.subtask_creators(0) == ("b", "b", "b", "b")
    assert library._birth.birth_states == [right[:3], right[3:6], right[6:9], right[9:12]]


def test_library_scope_interleaves_the_foragers_discoveries():
    config = OnlineConfig(
        genesis_factors=(6, 2), birth_scope="library", refresh_interval=1, subtask_partition="none"
    )
    library, left, right = _two_explorers(config)
    states = np.asarray(library.view().layers[0].states)
    column = library.view().factors[0].subtask_factor[:, 0]
    boosted = set(states[column == column.max()].tolist())
    assert boosted & set(left) and boosted & set(right)  # the contrast the option fixes


@pytest.mark.parametrize("scope", ["creator", "creator_block", "forager", "visits"])
def test_birth_scopes_are_independent_of_the_record_order(scope):
    config = OnlineConfig(genesis_factors=(3, 2), birth_scope=scope, nmf_interval=20)
    passive, moves, agents = env_tables(rooms_env(n_agents=3))
    stream = random_walk_stream(passive, agents, 0, 150, seed=9)
    one = SharedTaskLibrary(passive, moves, config, agents=agents)
    two = SharedTaskLibrary(passive, moves, config, agents=agents)
    feed(one, stream)
    feed(two, stream, order=lambda step: list(reversed(step)))
    assert_snapshots_equal(snapshot(one), snapshot(two))


def test_bad_birth_scope_is_rejected():
    with pytest.raises(
        ValueError,
        match="birth_scope must be 'library', 'creator', 'creator_block', 'forager' or 'visits'",
    ):
        OnlineConfig(birth_scope="agent")


def test_grow_factors_birth_rows_checks():
    factors = FactorPair(np.ones((4, 1)), np.ones((1, 4)))
    with pytest.raises(ValueError, match="not both"):
        grow_factors(factors, 6, 2, birth_block=2, birth_rows=[[0], [1]])
    with pytest.raises(ValueError, match="a block for each of the 2 subtasks"):
        grow_factors(factors, 6, 2, birth_rows=[[0]])
    grown = grow_factors(factors, 6, 2, boost=3.0, birth_rows=[[0, 1], [4, 5, 9, -1]])
    column = grown.subtask_factor[:, 1]
    np.testing.assert_array_equal(column[4:] / column[0], [3.0, 3.0])  # 9 and -1 skipped
    np.testing.assert_array_equal(
        grown.subtask_factor[:, 0], factors.subtask_factor[:, 0].tolist() + [1.0, 1.0]
    )
