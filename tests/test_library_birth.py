"""shared_library.birth and .provenance: one class per birth rule behind one protocol."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from library_fixtures import env_tables, rooms_env

from mlmdp_marl.experience import Experience
from mlmdp_marl.online import BIRTH_SCOPES, OnlineConfig
from mlmdp_marl.view import LibraryView
from shared_library import LibraryView as ReExported
from shared_library import SharedTaskLibrary, birth, partition
from shared_library.birth import BIRTH_RULES, BirthRule, LibraryBirth, make_birth_rule
from shared_library.provenance import Provenance


def test_the_view_lives_in_the_core_and_is_re_exported():
    assert ReExported is LibraryView
    assert not hasattr(LibraryView, "base_stamp")
    passive, moves, agents = env_tables(rooms_env())
    view = SharedTaskLibrary(passive, moves, agents=agents).view()
    assert isinstance(view, LibraryView) and view.n_layers == 0 and view.n_subtasks(0) == 0


def test_every_birth_scope_has_exactly_one_rule():
    assert set(BIRTH_RULES) == set(BIRTH_SCOPES)
    for scope in BIRTH_SCOPES:
        rule = make_birth_rule(OnlineConfig(birth_scope=scope), 10)
        assert isinstance(rule, BirthRule) and rule.name == scope
        assert rule.first_visits == (scope == "visits") and rule.refined and rule.count == 0
    rooms = make_birth_rule(OnlineConfig(), 10, np.zeros(10, dtype=np.int64))
    assert isinstance(rooms, birth.GivenRooms) and isinstance(rooms, BirthRule)
    assert not rooms.refined and not rooms.first_visits


def test_community_cells_wrap_the_rule_of_the_birth_scope():
    for scope in BIRTH_SCOPES:
        cells = make_birth_rule(OnlineConfig(birth_scope=scope), 10)
        assert isinstance(cells, birth.CommunityCells) and isinstance(cells, BirthRule)
        assert type(cells.scope) is BIRTH_RULES[scope] and cells.name == scope
        plain = make_birth_rule(OnlineConfig(birth_scope=scope, subtask_partition="voronoi"), 10)
        assert type(plain) is BIRTH_RULES[scope]


def _two_cliques(size: int) -> sp.csr_array:
    """Two cliques of ``size`` nodes joined by one edge (nodes size - 1 and size)."""
    n = 2 * size
    dense = np.zeros((n, n), dtype=np.int8)
    dense[:size, :size] = dense[size:, size:] = 1
    dense[size - 1, size] = dense[size, size - 1] = 1
    np.fill_diagonal(dense, 0)
    return sp.csr_array(dense)


def test_community_cells_are_born_one_per_community_credited_to_their_main_finder():
    graph, ids = _two_cliques(6), np.arange(12, dtype=np.int64) + 100  # cells 100-105, 106-111
    config = OnlineConfig(partition_resolution=0.5)
    assert partition.community_labels(graph, ids, 0.5).max() == 1  # two communities

    def known_map():
        return graph, ids

    cells = make_birth_rule(config, 200)
    assert cells.labels is None
    assert cells.births_at_build(known_map, 0, ["a", "b"]) == ["a", "a"]  # nobody found any
    # b finds the second clique first, then a finds most of the first and b one state of it
    for agent, state in [("b", 106), ("b", 107), ("a", 100), ("a", 101), ("b", 102)]:
        assert cells.discover(agent, state) is False  # discoveries make no subtask themselves
    cells.discover("a", 106)  # found before: its finder stays b
    # births in the order of each community's first discovery
    assert cells.births_at_build(known_map, 0, ["a", "b"]) == ["b", "a"]
    assert cells.births_at_build(known_map, 1, ["a", "b"]) == ["a"]  # the last-found one
    assert cells.births_at_build(known_map, 2, ["a", "b"]) == []
    assert cells.births_at_build(known_map, 0, []) == []  # only map-only members
    assert cells.births_at_build(known_map, 1, ["c"]) == ["c"]  # no member found any: the first
    np.testing.assert_array_equal(cells.labels, partition.community_labels(graph, ids, 0.5))
    assert cells.count == 0
    assert cells.to_state()["cell_found"] == [
        [106, "b"],
        [107, "b"],
        [100, "a"],
        [101, "a"],
        [102, "b"],
    ]
    again = make_birth_rule(config, 200)
    again.load_state(cells.to_state())
    assert again.to_state() == cells.to_state()
    assert again.births_at_build(known_map, 0, ["a", "b"]) == ["b", "a"]
    # rules born by count never read the map
    counted = make_birth_rule(OnlineConfig(subtask_partition="voronoi"), 200)
    assert counted.births_at_build(lambda: 1 / 0, 0, ["a"]) == []


@pytest.mark.parametrize("scope", BIRTH_SCOPES)
def test_a_rules_state_round_trips(scope):
    def fed():
        rule = make_birth_rule(
            OnlineConfig(birth_scope=scope, genesis_factors=(3, 2), subtask_partition="voronoi"),
            20,
        )
        for step, state in enumerate(range(0, 14)):
            agent = "ab"[step % 2]
            if rule.first_visits:
                rule.visit(agent, state, state + 1)
            rule.discover(agent, state)
        return rule

    rule = fed()
    again = make_birth_rule(
        OnlineConfig(birth_scope=scope, genesis_factors=(3, 2), subtask_partition="voronoi"), 20
    )
    again.load_state(rule.to_state())
    again.count = rule.count
    assert again.to_state() == rule.to_state()
    for state in (15, 16, 17, 18):  # the same births from here on
        assert again.discover("a", state) == rule.discover("a", state)
    assert again.to_state() == rule.to_state()


def test_the_library_rule_counts_k_discoveries_of_anyone():
    rule = LibraryBirth(OnlineConfig(genesis_factors=(3, 2)), 10)
    assert [rule.discover(a, s) for a, s in zip("abab", range(4), strict=True)] == [
        False,
        False,
        True,
        False,
    ]
    assert rule.count == 1


def test_a_new_rule_is_one_class_and_one_registry_entry(monkeypatch):
    """A rule born on every second discovery, registered under an existing scope's name."""

    class EverySecond(LibraryBirth):
        name = "library"

        def discover(self, agent, state):
            self.count += 1
            if self.count >= 2:
                self.count = 0
                return True
            return False

    monkeypatch.setitem(BIRTH_RULES, "library", EverySecond)
    passive, moves, _ = env_tables(rooms_env(n_agents=1))
    library = SharedTaskLibrary(
        passive, moves, OnlineConfig(subtask_partition="voronoi"), agents=["a"]
    )
    for state in range(10):  # stays: the states in order, each a transition it can make
        library.record("a", Experience(state, state, 0.0))
        library.commit()
    assert library.n_subtasks(0) == 5  # ten states seen, one subtask per two


def test_provenance_tracks_creators_users_and_main_subtasks():
    from mlmdp_marl.online import FactorPair

    provenance = Provenance(5, 2)
    provenance.born(0, "a")
    provenance.born(0, "b")
    provenance.born(1, "b")
    assert provenance.subtask_creators(0) == ("a", "b")
    assert provenance.subtask_creators(1) == ("b",)
    provenance.visit("c", 3)  # no main subtasks yet: no user
    assert provenance.subtask_users() == (frozenset("a"), frozenset("b"))
    np.testing.assert_array_equal(provenance.main_subtasks(), [-1] * 5)

    class Model:
        states = np.array([1, 3, 4])

    D = np.array([[1.0, 0.0], [0.2, 0.9], [0.0, 0.0]])
    provenance.set_main(Model(), FactorPair(D, D.T))
    np.testing.assert_array_equal(provenance.main_subtasks(), [-1, 0, -1, 1, -1])
    provenance.visit("c", 3)
    provenance.visit("c", 4)  # an all-zero row: no subtask
    assert provenance.subtask_users() == (frozenset("a"), frozenset("bc"))
    again = Provenance(5, 2)
    again.load_state(provenance.to_state())
    assert again.subtask_users() == provenance.subtask_users()
    assert again.subtask_creators(1) == ("b",)
