"""shared_library.store: schema-3 checkpoints hold their environment; schema 2 still loads."""

from __future__ import annotations

import hashlib
import io
import json

import numpy as np
import pytest
from library_fixtures import (
    MAGIC,
    SMALL_CONFIG,
    assert_snapshots_equal,
    corridor_env,
    env_tables,
    feed,
    random_walk_stream,
    read_library_file,
    rooms_env,
    snapshot,
)

from mlmdp_marl.online import OnlineConfig
from shared_library import SCHEMA_VERSION, SharedTaskLibrary
from shared_library.store import SUPPORTED_SCHEMAS

VISITS = OnlineConfig(genesis_factors=(3, 2), nmf_interval=20, birth_scope="visits")


def _stream(tables, steps=160):
    passive, _, agents = tables
    layout = rooms_env().unwrapped.layout
    starts = [layout.state_of(1, 1), layout.state_of(1, 9), layout.state_of(1, 13)]
    parts = [
        random_walk_stream(passive, [a], s, steps, seed=70 + i)
        for i, (a, s) in enumerate(zip(agents, starts, strict=True))
    ]
    return [sum(step, []) for step in zip(*parts, strict=True)]


@pytest.fixture(scope="module")
def stream(tables):
    return _stream(tables)


def _grown(tables, stream, config=SMALL_CONFIG, steps=80):
    passive, moves, agents = tables
    library = SharedTaskLibrary(passive, moves, config, agents=agents)
    feed(library, stream[:steps])
    return library


def _as_schema_2(path, out):
    """The file at ``path`` as schema 2 wrote it: no environment arrays, version 2."""
    header, arrays = read_library_file(path)
    header["schema_version"] = 2
    for name in ("passive_indptr", "passive_indices", "passive_data", "move_table"):
        del arrays[name]
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    raw = json.dumps(header, sort_keys=True).encode()
    body = len(raw).to_bytes(8, "little") + raw + buffer.getvalue()
    out.write_bytes(MAGIC + hashlib.sha256(body).digest() + body)
    return out


def test_the_schema_is_3_and_2_still_loads():
    assert SCHEMA_VERSION == 3
    assert SUPPORTED_SCHEMAS == (2, 3)


def test_a_checkpoint_holds_its_environment(tmp_path, tables, stream):
    passive, moves, _ = tables
    library = _grown(tables, stream)
    path = tmp_path / "library.bin"
    library.save(path)
    header, arrays = read_library_file(path)
    assert header["schema_version"] == 3
    np.testing.assert_array_equal(arrays["move_table"], moves)
    np.testing.assert_array_equal(arrays["passive_indptr"], passive.indptr)
    np.testing.assert_array_equal(arrays["passive_indices"], passive.indices)
    np.testing.assert_array_equal(arrays["passive_data"], passive.data)


@pytest.mark.parametrize("config", [SMALL_CONFIG, VISITS])
def test_load_from_the_path_alone_continues_bit_for_bit(tmp_path, tables, stream, config):
    straight = _grown(tables, stream, config)
    path = tmp_path / "library.bin"
    straight.save(path)
    resumed = SharedTaskLibrary.load(path)
    assert_snapshots_equal(snapshot(straight), snapshot(resumed), "loaded")
    for t, step in enumerate(stream[80:]):
        for library in (straight, resumed):
            feed(library, [step])
        assert_snapshots_equal(snapshot(straight), snapshot(resumed), f"step {t}")


def test_given_tables_are_checked_against_the_stored_ones(tmp_path, tables, stream):
    passive, moves, _ = tables
    library = _grown(tables, stream)
    path = tmp_path / "library.bin"
    library.save(path)
    assert SharedTaskLibrary.load(path, passive, moves).version == library.version
    assert SharedTaskLibrary.load(path, move_table=moves).version == library.version
    assert SharedTaskLibrary.load(path, passive_dynamics=passive).version == library.version
    other_moves = moves.copy()
    other_moves[[0, 1]] = other_moves[[1, 0]]
    with pytest.raises(ValueError, match="move_table"):
        SharedTaskLibrary.load(path, passive, other_moves)
    with pytest.raises(ValueError, match="move_table"):
        SharedTaskLibrary.load(path, move_table=moves[:, :2])
    other_passive, _, _ = env_tables(corridor_env(n_states=passive.shape[0]))
    with pytest.raises(ValueError, match="passive_dynamics.*another environment"):
        SharedTaskLibrary.load(path, passive_dynamics=other_passive)


def test_a_schema_2_file_loads_with_the_tables_and_continues_bit_for_bit(tmp_path, tables, stream):
    passive, moves, _ = tables
    straight = _grown(tables, stream, VISITS)
    straight.save(tmp_path / "now.bin")
    old = _as_schema_2(tmp_path / "now.bin", tmp_path / "old.bin")
    resumed = SharedTaskLibrary.load(old, passive, moves)
    for t, step in enumerate(stream[80:120]):
        for library in (straight, resumed):
            feed(library, [step])
        assert_snapshots_equal(snapshot(straight), snapshot(resumed), f"step {t}")
    resumed.save(tmp_path / "again.bin")  # saved again in the current schema
    assert read_library_file(tmp_path / "again.bin")[0]["schema_version"] == 3


def test_a_schema_2_file_without_the_tables_is_refused_saying_how(tmp_path, tables, stream):
    passive, moves, _ = tables
    _grown(tables, stream).save(tmp_path / "now.bin")
    old = _as_schema_2(tmp_path / "now.bin", tmp_path / "old.bin")
    for kwargs in ({}, {"passive_dynamics": passive}, {"move_table": moves}):
        with pytest.raises(ValueError, match="schema-2.*passive_dynamics= and move_table="):
            SharedTaskLibrary.load(old, **kwargs)


def test_a_stored_environment_that_does_not_match_its_digest_is_rejected(tmp_path, tables, stream):
    _grown(tables, stream).save(tmp_path / "now.bin")
    header, arrays = read_library_file(tmp_path / "now.bin")
    arrays["passive_data"][:2] += [0.125, -0.125]  # still distributions, not the digest's
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    raw = json.dumps(header, sort_keys=True).encode()
    body = len(raw).to_bytes(8, "little") + raw + buffer.getvalue()
    path = tmp_path / "bad.bin"
    path.write_bytes(MAGIC + hashlib.sha256(body).digest() + body)
    with pytest.raises(ValueError, match="malformed library payload"):
        SharedTaskLibrary.load(path)


def test_a_checkpoint_records_the_foragers_configs(tmp_path) -> None:
    from mlmdp_marl.agents import ForagerConfig
    from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
    from shared_library import SharedTaskLibrary

    env = make_env(n_agents=2, max_cycles=200, n_rooms=3, room_size=3)
    foragers, libraries = make_foragers("online", env, 0, library="shared")
    play_foragers(env, foragers, libraries, seed=0, steps=150, checkpoints=[150])
    library = libraries["forager_0"]
    configs = {"forager_0": ForagerConfig(), "forager_1": ForagerConfig(novelty_sharpness=9.0)}
    path = tmp_path / "library.bin"
    library.save(path, forager_configs=configs)
    back = SharedTaskLibrary.load(path)
    assert back.forager_configs == configs
    assert back.config == library.config
    with pytest.raises(ValueError, match="forager_9"):
        library.save(path, forager_configs={"forager_9": ForagerConfig()})
    with pytest.raises(TypeError, match="ForagerConfig"):
        library.save(path, forager_configs={"forager_0": {"novelty_sharpness": 1.0}})
    assert SharedTaskLibrary.load(path).forager_configs == configs  # the failed saves wrote nothing
