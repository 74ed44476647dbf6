"""Map-only members and ``birth_scope="visits"``: a forager's own hierarchy on a shared map.

A map-only member's records teach the library states and nothing else (no genesis, counts,
users or buffer). With "visits" every state a forager visits for the first time counts towards
its next subtask, known to the library or not, and seeds it; with one forager that is the
library's rule, bit for bit. ``make_foragers(library="map")`` gives each forager such a library
with every other forager as a map-only member.
"""

from __future__ import annotations

import copy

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
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary

VISITS = OnlineConfig(genesis_factors=(3, 2), nmf_interval=20, birth_scope="visits")


def _run(config: OnlineConfig, steps: int, seed: int = 3):
    env = make_env(n_agents=1, max_cycles=steps, n_rooms=6)
    foragers, libraries = make_foragers("online", env, seed, config=config, library="shared")
    result = play_foragers(env, foragers, libraries, seed=seed, steps=steps, checkpoints=[steps])
    return result, next(iter(libraries.values()))


def test_visits_with_one_forager_is_the_library_rule_bit_for_bit():
    by_library, library_a = _run(OnlineConfig(birth_scope="library"), 1500)
    by_visits, library_b = _run(OnlineConfig(birth_scope="visits"), 1500)
    assert library_a.n_subtasks(0) >= 4
    assert by_library.goals_at == by_visits.goals_at
    assert_snapshots_equal(snapshot(library_a), snapshot(library_b))


@pytest.mark.parametrize("growth, buffer", [(0.3, None), (0.0, 50), (0.3, 50)])
def test_visits_is_the_library_rule_with_held_back_rebuilds_and_a_buffer(growth, buffer):
    """Rebuilds held back by refresh_growth (and a buffer's higher-layer builds) do not make
    "visits" grow factors the library rule would not: one forager, step by step."""
    passive, moves, agents = env_tables(rooms_env(n_agents=1, n_rooms=6))
    stream = random_walk_stream(passive, agents[:1], 0, 400, seed=1)
    libraries = [
        SharedTaskLibrary(
            passive,
            moves,
            OnlineConfig(
                genesis_factors=(3, 2),
                nmf_interval=20,
                refresh_growth=growth,
                buffer_size=buffer,
                birth_scope=scope,
                subtask_partition="voronoi",
            ),
            agents=agents[:1],
        )
        for scope in ("library", "visits")
    ]
    for t, step in enumerate(stream):
        for library in libraries:
            feed(library, [step])
        assert_snapshots_equal(snapshot(libraries[0]), snapshot(libraries[1]), f"step {t}")
    assert libraries[0].n_subtasks(0) >= 4


def _walk(library, agent, states):
    """Show ``agent`` the ``states`` in order, one per step, as stays (a transition every state
    can make, so the order need not be a path of the map)."""
    for state in states:
        library.record(agent, Experience(state, state, 0.0))
        library.commit()


def test_map_only_records_teach_states_and_nothing_else():
    passive, moves, _ = env_tables(rooms_env(n_agents=2))
    config = OnlineConfig(  # the birth blocks' seeding, whose rows are checked
        genesis_factors=(4, 2),
        birth_scope="visits",
        refresh_interval=1,
        buffer_size=100,
        subtask_partition="none",
    )
    library = SharedTaskLibrary(passive, moves, config, agents=["a"])
    library.join("m", map_only=True)
    assert library.agents == ("a", "m") and library.map_members == ("m",)
    path = list(range(12))
    _walk(library, "m", path)
    assert library.n_seen == 12
    assert library.view().layers  # the map is modelled
    assert library.n_subtasks(0) == 0  # but no subtask: the map-only member makes none
    assert not library.view().shared_counts.any()
    assert library.subtask_users() == ()
    assert len(library._buffer) == 0  # nor the higher-layer buffer
    # "a" now walks the known states: its first visits make its own subtasks
    _walk(library, "a", path)
    assert library.n_seen == 12
    assert library.n_subtasks(0) == 3  # 12 first visits / k^0 = 4
    assert library.subtask_creators(0) == ("a", "a", "a")
    assert library._birth.birth_states == [path[0:4], path[4:8], path[8:12]]
    assert all(users == frozenset({"a"}) for users in library.subtask_users())
    assert library.view().shared_counts.sum() == 12  # a's 12 visits (stays) only
    assert list(library._buffer) == path
    states = np.asarray(library.view().layers[0].states)
    D = library.view().factors[0].subtask_factor
    assert D.shape[1] == 3  # the factors grew although no state was new to the library
    for j in range(3):  # each column seeded (x birth_boost) on its block of first visits
        boosted = set(states[D[:, j] == D[:, j].max()].tolist())
        assert set(path[4 * j : 4 * j + 4]) <= boosted


def test_a_map_only_member_can_not_change_role_and_bad_flags_are_rejected():
    passive, moves, _ = env_tables(rooms_env(n_agents=2))
    library = SharedTaskLibrary(passive, moves, VISITS, agents=["a"])
    library.join("m", map_only=True)
    library.join("m", map_only=True)  # joining again in the same role is a no-op
    with pytest.raises(ValueError, match="already a full member"):
        library.join("a", map_only=True)
    with pytest.raises(ValueError, match="already a map-only member"):
        library.join("m")
    with pytest.raises(ValueError, match="map_only must be a bool"):
        library.join("x", map_only=1)
    assert library.agents == ("a", "m") and library.map_members == ("m",)
    for scope in ("library", "creator", "creator_block", "forager"):
        other = SharedTaskLibrary(passive, moves, OnlineConfig(birth_scope=scope), agents=["a"])
        with pytest.raises(ValueError, match="needs birth_scope='visits'"):
            other.join("m", map_only=True)
        assert other.agents == ("a",) and other.map_members == ()
    with pytest.raises(ValueError, match="birth_scope 'visits'"):
        make_foragers(
            "online",
            rooms_env(n_agents=2),
            0,
            config=OnlineConfig(birth_scope="creator"),
            library="map",
        )
    with pytest.raises(ValueError, match="finite"):
        library.record("m", Experience(0, 1, float("nan")))
    library.commit()
    assert library.n_seen == 0


def test_save_load_continue_with_map_members_is_bit_identical(tmp_path):
    env = rooms_env(n_agents=3)
    passive, moves, agents = env_tables(env)
    layout = env.unwrapped.layout
    starts = [layout.state_of(1, 1), layout.state_of(1, 9), layout.state_of(1, 13)]
    parts = [
        random_walk_stream(passive, [a], s, 300, seed=60 + i)
        for i, (a, s) in enumerate(zip(agents, starts, strict=True))
    ]
    stream = [sum(step, []) for step in zip(*parts, strict=True)]

    config = OnlineConfig(genesis_factors=(2, 2), nmf_interval=20, birth_scope="visits")

    def fresh():
        library = SharedTaskLibrary(passive, moves, config, agents=agents[:1])
        for other in agents[1:]:
            library.join(other, map_only=True)
        return library

    straight, resumed = fresh(), fresh()
    path = tmp_path / "map.bin"
    for t, step in enumerate(stream):
        for library in (straight, resumed):
            feed(library, [step])
        if t == 14:
            resumed.save(path)
            resumed = SharedTaskLibrary.load(path, passive, moves, config)
            assert resumed.map_members == tuple(agents[1:])
            born_before = resumed.n_subtasks(0)
        assert_snapshots_equal(snapshot(straight), snapshot(resumed), f"step {t}")
    assert 1 <= born_before < straight.n_subtasks(0)  # births before and after the reload
    assert set(straight.subtask_creators(0)) == {agents[0]}


def test_map_libraries_share_the_map_and_keep_their_own_subtasks():
    env = make_env(n_agents=3, max_cycles=800, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 5, config=OnlineConfig(), library="map")
    agents = sorted(foragers)
    for a in agents:
        library = libraries[a]
        assert library.config.birth_scope == "visits"
        assert library.map_members == tuple(b for b in agents if b != a)
    assert len({id(lib) for lib in libraries.values()}) == 3
    result = play_foragers(env, foragers, libraries, seed=5, steps=800, checkpoints=[800])
    seen = [set(libraries[a].seen_states.tolist()) for a in agents]
    assert seen[0] == seen[1] == seen[2]  # one map, learned from all three
    starts = set(env.unwrapped.layout.start_states.tolist())
    anyone = set().union(*(np.flatnonzero(foragers[a].counts).tolist() for a in agents))
    assert seen[0] == anyone | (starts & seen[0])  # exactly the states somebody was in
    # some forager's library knows states that forager was never in: it learned them from others
    assert any(np.count_nonzero(foragers[a].counts) + len(starts) < len(seen[0]) for a in agents)
    for a in agents:
        library = libraries[a]
        assert library.n_subtasks(0) >= 2
        assert set(library.subtask_creators(0)) == {a}  # every subtask from its own visits
        assert result.subtasks_borrowed[a] == 0
        assert result.subtasks_created[a] == library.n_subtasks(0)
        own = foragers[a].counts
        np.testing.assert_array_equal(library.view().shared_counts, own)  # its visits only


def test_map_mode_is_deterministic_in_any_dict_order():
    def run(reverse):
        env = make_env(n_agents=3, max_cycles=400, n_rooms=6)
        foragers, libraries = make_foragers("online", env, 9, library="map")
        if reverse:
            foragers = dict(reversed(list(foragers.items())))
            libraries = dict(reversed(list(libraries.items())))
        result = play_foragers(
            env, copy.copy(foragers), libraries, seed=9, steps=400, checkpoints=[400]
        )
        return result.goals_at, {a: f.counts.tobytes() for a, f in sorted(foragers.items())}

    assert run(False) == run(True)


def test_borrowed_share_is_the_visit_weighted_share_of_others_subtasks():
    env = make_env(n_agents=3, max_cycles=800, n_rooms=6)
    foragers, libraries = make_foragers("online", env, 2, library="shared")
    result = play_foragers(env, foragers, libraries, seed=2, steps=800, checkpoints=[800])
    library = libraries["forager_0"]
    creators = library.subtask_creators(0)
    main = library.main_subtasks()
    assert main.shape == (library.n_states,) and main.max() == len(creators) - 1
    for a, forager in foragers.items():
        counts = forager.counts
        others = sum(
            counts[s] for s in range(library.n_states) if main[s] >= 0 and creators[main[s]] != a
        )
        assert result.borrowed_share[a] == pytest.approx(others / counts.sum(), rel=1e-12)
        assert 0.0 <= result.borrowed_share[a] <= 1.0  # 1: it created none of the subtasks
    assert 0.0 < min(result.borrowed_share.values()) < 1.0  # the creators visit their own
    assert max(result.borrowed_share.values()) > 0.0  # and others' subtasks
    for mode in ("independent", "map"):
        env = make_env(n_agents=3, max_cycles=400, n_rooms=6)
        foragers, libraries = make_foragers("online", env, 2, library=mode)
        result = play_foragers(env, foragers, libraries, seed=2, steps=400, checkpoints=[400])
        assert set(result.borrowed_share.values()) == {0.0}


def _rewrite_header(path, change):
    """A well-formed library file at ``path`` with its JSON header changed by ``change``."""
    import hashlib
    import json

    blob = path.read_bytes()
    magic, start = blob[:8], 8 + 32 + 8
    size = int.from_bytes(blob[start - 8 : start], "little")
    header = change(json.loads(blob[start : start + size]))
    raw = json.dumps(header, sort_keys=True).encode()
    body = len(raw).to_bytes(8, "little") + raw + blob[start + size :]
    path.write_bytes(magic + hashlib.sha256(body).digest() + body)


@pytest.mark.parametrize(
    "change",
    [
        lambda h: {**h, "map_only": ["ghost"]},
        lambda h: {**h, "map_only": "m"},
        lambda h: {**h, "visited": {"a": [-1]}},
        lambda h: {**h, "visited": {"a": [10**6]}},
        lambda h: {**h, "visited": {"m": [0]}},  # a map-only member has no first visits
        lambda h: {**h, "visited": {"a": "0"}},
    ],
)
def test_a_malformed_map_header_is_rejected(tmp_path, change):
    passive, moves, _ = env_tables(rooms_env(n_agents=2))
    library = SharedTaskLibrary(passive, moves, VISITS, agents=["a"])
    library.join("m", map_only=True)
    _walk(library, "m", list(range(6)))
    _walk(library, "a", list(range(4)))
    path = tmp_path / "map.bin"
    library.save(path)
    SharedTaskLibrary.load(path, passive, moves, VISITS)  # the file itself loads
    _rewrite_header(path, change)
    with pytest.raises(ValueError, match="malformed"):
        SharedTaskLibrary.load(path, passive, moves, VISITS)


def test_library_config_gives_map_libraries_the_visits_scope():
    from mlmdp_marl.experiments.episodes import library_config

    default = OnlineConfig()
    assert library_config(default, "shared") is default
    assert library_config(OnlineConfig(birth_scope="creator"), "independent").birth_scope == (
        "creator"
    )
    assert library_config(default, "map").birth_scope == "visits"
    assert library_config(default, "map").genesis_factors == default.genesis_factors
    with pytest.raises(ValueError, match="birth_scope 'visits'"):
        library_config(OnlineConfig(birth_scope="forager"), "map")


def test_forage_records_the_visits_scope_and_rejects_another(tmp_path):
    from mlmdp_marl.experiments import cli
    from mlmdp_marl.experiments.results import read_results

    out = tmp_path / "map"
    common = ["forage", "--agents", "2", "--steps", "300", "--runs", "1", "--jobs", "1"]
    common += ["--no-sweeper", "--no-progress", "--backend", "serial", "--library", "map"]
    assert cli.main([*common, "--out", str(out)]) == 0
    rows, manifest = read_results(out)
    assert manifest["config"]["config"]["birth_scope"] == "visits"
    assert {r["condition"] for r in rows} == {"online-map"}
    with pytest.raises(SystemExit, match="birth_scope 'visits'"):
        cli.main([*common, "--birth-scope", "creator", "--out", str(tmp_path / "bad")])
    assert not (tmp_path / "bad").exists()
