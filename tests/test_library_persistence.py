"""SharedTaskLibrary.save / load: round trips, bad files, crash safety, continuation."""

from __future__ import annotations

import copy
import glob
import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from library_fixtures import (
    COMMUNITIES_CONFIG,
    MAGIC,
    SMALL_CONFIG,
    assert_snapshots_equal,
    corridor_env,
    env_tables,
    feed,
    random_walk_stream,
    read_library_file,
    rooms_env,
    run_loop,
    snapshot,
    snapshot_digest,
)

from mlmdp_marl.experience import Experience
from mlmdp_marl.experiments.episodes import make_foragers
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary
from shared_library.library import SCHEMA_VERSION

TESTS = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(TESTS)

CONFIGS = {  # the birth rules on Voronoi cells, and the default community cells
    "weights": SMALL_CONFIG,
    "mixture": OnlineConfig(
        genesis_factors=(3, 2), mixture_basis=True, nmf_interval=20, subtask_partition="voronoi"
    ),
    "shared-accumulated": OnlineConfig(
        genesis_factors=(4, 2, 2), higher_reward="accumulated", subtask_partition="voronoi"
    ),
    **{
        f"{scope.replace('_', '-')}-births": OnlineConfig(
            genesis_factors=(3, 2), nmf_interval=20, birth_scope=scope, subtask_partition="voronoi"
        )
        for scope in ("forager", "creator", "creator_block", "visits")
    },
    "communities": COMMUNITIES_CONFIG,
    "communities-visits": OnlineConfig(
        genesis_factors=(3, 2), nmf_interval=20, birth_scope="visits"
    ),
}


@pytest.fixture(scope="module")
def stream(tables):
    passive, _, agents = tables
    layout = rooms_env().unwrapped.layout
    starts = [layout.state_of(1, 1), layout.state_of(1, 9), layout.state_of(1, 13)]
    parts = [
        random_walk_stream(passive, [a], s, 400, seed=40 + i)
        for i, (a, s) in enumerate(zip(agents, starts, strict=True))
    ]
    return [sum(step, []) for step in zip(*parts, strict=True)]


def grown(tables, stream, config=SMALL_CONFIG, steps=157):
    passive, moves, agents = tables
    library = SharedTaskLibrary(passive, moves, config, agents=agents)
    feed(library, stream[:steps])
    return library


def load(path, tables, config=None):
    passive, moves, _ = tables
    return SharedTaskLibrary.load(path, passive, moves, config)


@pytest.fixture
def saved(tmp_path, tables, stream):
    library = grown(tables, stream)
    path = tmp_path / "library.bin"
    library.save(path)
    return library, path, path.read_bytes()


# ----------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_round_trip_restores_every_observable(tmp_path, tables, stream, name) -> None:
    config = CONFIGS[name]
    library = grown(tables, stream, config)
    path = tmp_path / "lib.bin"
    library.save(path)
    loaded = load(path, tables, config)
    assert_snapshots_equal(snapshot(library), snapshot(loaded))
    assert loaded.config == config
    assert repr(loaded) == repr(library)
    again = load(path, tables)  # config=None uses the saved one
    assert again.config == config
    # The file itself: the saved header and arrays describe the library.
    header, arrays = read_library_file(path)
    assert header["schema_version"] == SCHEMA_VERSION
    assert header["version"] == library.version
    np.testing.assert_array_equal(arrays["seen"], library.seen_states)
    np.testing.assert_array_equal(arrays["shared_counts"], library.view().shared_counts)
    assert not glob.glob(str(tmp_path / ".library-*"))  # no temporary file left behind


def test_round_trip_of_a_fresh_library(tmp_path, tables) -> None:
    passive, moves, agents = tables
    library = SharedTaskLibrary(passive, moves, SMALL_CONFIG, agents=agents)
    library.save(tmp_path / "empty.bin")
    loaded = load(tmp_path / "empty.bin", tables, SMALL_CONFIG)
    assert_snapshots_equal(snapshot(library), snapshot(loaded))
    assert loaded.n_seen == 0 and loaded.view().layers == ()


def test_save_refuses_pending_records(tmp_path, tables, stream) -> None:
    library = grown(tables, stream, steps=20)
    library.record("forager_0", Experience(0, 1, 0.0))
    with pytest.raises(ValueError, match="commit"):
        library.save(tmp_path / "x.bin")
    assert not os.path.exists(tmp_path / "x.bin")


def test_save_overwrites_atomically_and_cleans_up_on_failure(
    tmp_path, tables, stream, monkeypatch
) -> None:
    library = grown(tables, stream, steps=60)
    path = tmp_path / "lib.bin"
    library.save(path)
    before = path.read_bytes()
    feed(library, stream[60:90])

    def broken_replace(*_):
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk on fire"):
        library.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before  # the previous checkpoint is intact
    assert sorted(os.listdir(tmp_path)) == ["lib.bin"]  # and the temporary file is gone
    library.save(path)
    assert load(path, tables).version == library.version


# ----------------------------------------------------------------------------- bad files
def write(tmp_path, data: bytes, name="bad.bin"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


@pytest.fixture
def count_constructions(monkeypatch):
    """Count SharedTaskLibrary constructions (a rejected file must build nothing)."""
    calls = []
    original = SharedTaskLibrary.__init__

    def counting(self, *args, **kwargs):
        calls.append(1)
        original(self, *args, **kwargs)

    monkeypatch.setattr(SharedTaskLibrary, "__init__", counting)
    return calls


@pytest.mark.parametrize("fraction", [0.0, 0.001, 0.01, 0.3, 0.6, 0.9, 0.999])
def test_truncated_files_are_rejected(tmp_path, tables, saved, fraction, count_constructions):
    _, _, blob = saved
    cut = int(len(blob) * fraction)
    path = write(tmp_path, blob[:cut])
    with pytest.raises(ValueError, match="truncated|not a mlmdp-marl library|corrupted"):
        load(path, tables)
    assert count_constructions == []


def test_a_file_missing_only_its_last_byte_is_rejected(tmp_path, tables, saved) -> None:
    _, _, blob = saved
    with pytest.raises(ValueError, match="truncated|corrupted"):
        load(write(tmp_path, blob[:-1]), tables)
    with pytest.raises(ValueError, match="corrupted"):
        load(write(tmp_path, blob + b"\0", "longer.bin"), tables)


# File layout: magic (8) | SHA-256 of the rest (32) | header length (8) | header | payload
HEADER_LENGTH_AT = len(MAGIC) + 32


def header_span(blob: bytes) -> tuple[int, int]:
    start = HEADER_LENGTH_AT + 8
    size = int.from_bytes(blob[HEADER_LENGTH_AT:start], "little")
    return start, start + size


@pytest.mark.parametrize("where", ["payload_first", "payload_middle", "payload_last"])
@pytest.mark.parametrize("bit", [0, 7])
def test_a_flipped_payload_bit_is_rejected(
    tmp_path, tables, saved, where, bit, count_constructions
) -> None:
    _, _, blob = saved
    _, end = header_span(blob)
    position = {
        "payload_first": end,
        "payload_middle": (end + len(blob)) // 2,
        "payload_last": len(blob) - 1,
    }[where]
    data = bytearray(blob)
    data[position] ^= 1 << bit
    with pytest.raises(ValueError, match="checksum|corrupted"):
        load(write(tmp_path, bytes(data)), tables)
    assert count_constructions == []


@pytest.mark.parametrize(
    "position", ["magic", "digest", "length_low", "length_high", "brace", "key_quote"]
)
def test_a_flipped_framing_bit_is_rejected(tmp_path, tables, saved, position) -> None:
    _, _, blob = saved
    start, _ = header_span(blob)
    offset = {
        "magic": 0,
        "digest": len(MAGIC) + 5,
        "length_low": HEADER_LENGTH_AT,
        "length_high": HEADER_LENGTH_AT + 4,
        "brace": start,
        "key_quote": start + 1,
    }[position]
    data = bytearray(blob)
    data[offset] ^= 0x08 if position == "length_low" else 0x01
    with pytest.raises(ValueError):
        load(write(tmp_path, bytes(data)), tables)


@pytest.mark.parametrize(
    "field", ['"version": ', '"step": ', '"subtask_counts": [', '"n_modelled": ']
)
def test_a_flipped_header_value_bit_is_rejected(tmp_path, tables, saved, field) -> None:
    _, _, blob = saved
    start, end = header_span(blob)
    offset = start + blob[start:end].index(field.encode()) + len(field)
    while chr(blob[offset + 1]).isdigit():
        offset += 1  # the last digit, so no leading zero appears
    assert chr(blob[offset]).isdigit()
    data = bytearray(blob)
    data[offset] ^= 0x01  # one digit becomes another: still valid JSON
    with pytest.raises(ValueError):
        load(write(tmp_path, bytes(data)), tables)


def foreign_files(tmp_path, blob: bytes) -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    buffer = io.BytesIO()
    np.savez(buffer, seen=np.arange(5), shared_counts=np.ones(39))
    start, end = header_span(blob)
    return {
        "empty": b"",
        "random": rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(),
        "json": json.dumps({"schema_version": 1, "config": {}}).encode(),
        "npz": buffer.getvalue(),
        "text": b"wwwww\nw   w\nwwwww\n",
        "magic_only": MAGIC,
        "magic_and_random": MAGIC + rng.integers(0, 256, 64, dtype=np.uint8).tobytes(),
        "payload_only": blob[end:],
    }


@pytest.mark.parametrize(
    "kind",
    ["empty", "random", "json", "npz", "text", "magic_only", "magic_and_random", "payload_only"],
)
def test_foreign_files_are_rejected(tmp_path, tables, saved, kind, count_constructions) -> None:
    _, _, blob = saved
    path = write(tmp_path, foreign_files(tmp_path, blob)[kind])
    with pytest.raises(ValueError, match="library|truncated|corrupted"):
        load(path, tables)
    assert count_constructions == []


def rewrite_header(blob: bytes, change) -> bytes:
    start, end = header_span(blob)
    header = json.loads(blob[start:end])
    header = change(header)
    raw = json.dumps(header, sort_keys=True).encode()
    body = len(raw).to_bytes(8, "little") + raw + blob[end:]
    return MAGIC + hashlib.sha256(body).digest() + body  # a well-formed file with that header


@pytest.mark.parametrize("version", [0, SCHEMA_VERSION + 1, "1", None])
def test_another_schema_version_is_rejected(
    tmp_path, tables, saved, version, count_constructions
) -> None:
    _, _, blob = saved
    data = rewrite_header(blob, lambda h: {**h, "schema_version": version})
    with pytest.raises(ValueError, match="schema version"):
        load(write(tmp_path, data), tables)
    assert count_constructions == []


@pytest.mark.parametrize("change", ["list", "missing_config", "missing_creators"])
def test_a_malformed_header_is_rejected_with_value_error(tmp_path, tables, saved, change):
    _, _, blob = saved

    def edit(header):
        if change == "list":
            return [header]
        key = change.removeprefix("missing_")
        return {k: v for k, v in header.items() if k != key}

    with pytest.raises(ValueError):
        load(write(tmp_path, rewrite_header(blob, edit)), tables)


@pytest.mark.parametrize(
    "config",
    [
        OnlineConfig(genesis_factors=(3, 3)),
        OnlineConfig(genesis_factors=(3, 2), buffer_size=500),
        OnlineConfig(genesis_factors=(3, 2), mixture_basis=True),
        OnlineConfig(genesis_factors=(3, 2), temperature=2.0),
    ],
)
def test_a_mismatched_config_is_rejected(tmp_path, tables, saved, config, count_constructions):
    _, path, _ = saved
    with pytest.raises(ValueError, match="config does not match"):
        load(path, tables, config)
    assert count_constructions == []


@pytest.mark.parametrize("other", ["more_rooms", "corridor_same_size", "bigger_rooms"])
def test_another_environments_dynamics_are_rejected(tmp_path, saved, other) -> None:
    _, path, _ = saved
    env = {
        "more_rooms": lambda: rooms_env(n_rooms=5),
        "corridor_same_size": lambda: corridor_env(n_states=39),
        "bigger_rooms": lambda: rooms_env(room_size=5),
    }[other]()
    passive, moves, _ = env_tables(env)
    with pytest.raises(ValueError, match="another environment"):
        SharedTaskLibrary.load(path, passive, moves)


# ----------------------------------------------------------------------------- crash safety
CHILD = r"""
import os, sys, time
import numpy as np
sys.path[:0] = [sys.argv[3], sys.argv[4]]
from library_fixtures import env_tables, rooms_env, snapshot, snapshot_digest
from mlmdp_marl.experience import Experience
from shared_library import SharedTaskLibrary

path, seed = sys.argv[1], int(sys.argv[2])
real_fdopen = os.fdopen

class SlowFile:
    # A file whose write() goes out in small chunks with pauses, so a kill lands mid-write.
    def __init__(self, handle):
        self.handle = handle
    def __enter__(self):
        return self
    def __exit__(self, *exc):
        return self.handle.__exit__(*exc)
    def write(self, data):
        print("W", flush=True)
        data = memoryview(data)
        step = max(1, len(data) // 40)
        for i in range(0, len(data), step):
            self.handle.write(data[i:i + step])
            self.handle.flush()
            time.sleep(0.004)
        return len(data)
    def flush(self):
        self.handle.flush()
    def fileno(self):
        return self.handle.fileno()
    def __getattr__(self, name):
        return getattr(self.handle, name)

os.fdopen = lambda fd, *a, **k: SlowFile(real_fdopen(fd, *a, **k))
P, M, agents = env_tables(rooms_env(n_rooms=8, room_size=5))
library = SharedTaskLibrary.load(path, P, M)  # the saved config
rng = np.random.default_rng(seed)
state = {a: int(rng.integers(P.shape[0])) for a in agents}
while True:
    for _ in range(3):
        library.view()
        for a in agents:
            lo, hi = P.indptr[state[a]], P.indptr[state[a] + 1]
            nxt = int(rng.choice(P.indices[lo:hi], p=P.data[lo:hi]))
            library.record(a, Experience(state[a], nxt, 0.0))
            state[a] = nxt
        library.commit()
    print("S", snapshot_digest(snapshot(library)), flush=True)
    library.save(path)
    print("D", flush=True)
"""


def test_sigkill_during_save_leaves_a_loadable_previous_checkpoint(tmp_path) -> None:
    config = OnlineConfig(genesis_factors=(10, 3))
    env = rooms_env(n_rooms=8, room_size=5)
    passive, moves, agents = env_tables(env)
    library = SharedTaskLibrary(passive, moves, config, agents=agents)
    feed(library, random_walk_stream(passive, agents, 0, 150, seed=1))
    path = tmp_path / "ckpt.bin"
    library.save(path)
    last_done = snapshot_digest(snapshot(library))
    child_env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    mid_write = 0
    outcomes = []
    for round_ in range(4):
        proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(path), str(round_), TESTS, ROOT],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=child_env,
            text=True,
        )
        pending, completed, killed_in_write = None, 0, False
        try:
            while True:
                line = proc.stdout.readline()
                assert line, f"child ended early: {proc.stderr.read()}"
                kind, *rest = line.split()
                if kind == "S":
                    pending = rest[0]
                elif kind == "D":
                    completed += 1
                    last_done = pending
                elif kind == "W" and completed >= 1 + round_ % 2:
                    time.sleep(0.01 * (1 + round_ % 3))  # well inside the ~160 ms write
                    killed_in_write = True
                    break
        finally:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            proc.stdout.close()
            proc.stderr.close()
        assert proc.returncode == -signal.SIGKILL
        leftovers = glob.glob(str(tmp_path / ".library-*"))
        partial = [p for p in leftovers if os.path.getsize(p) < os.path.getsize(path)]
        mid_write += bool(killed_in_write and partial)
        loaded = SharedTaskLibrary.load(path, passive, moves, config)
        digest = snapshot_digest(snapshot(loaded))
        assert digest in (last_done, pending), f"round {round_}: the checkpoint is neither save"
        outcomes.append(digest == last_done)
        last_done = digest
        for p in leftovers:
            os.unlink(p)
    assert mid_write >= 1  # at least one kill really landed inside a write
    assert all(outcomes)  # killed mid-write: the file is exactly the previous checkpoint
    # The surviving checkpoint continues normally.
    loaded.record(agents[0], Experience(0, 1, 0.0))
    loaded.commit()
    loaded.save(path)
    assert load(path, (passive, moves, agents)).version == loaded.version


STALLED_SAVE = r"""
import os, sys, time
sys.path[:0] = [sys.argv[2], sys.argv[3]]
from library_fixtures import SMALL_CONFIG, env_tables, feed, random_walk_stream, rooms_env
from shared_library import SharedTaskLibrary

def stalled_replace(source, target):
    # the save has written and fsynced its temporary file; it stops before the rename
    print("R", source, flush=True)
    time.sleep(600)

P, M, agents = env_tables(rooms_env(n_agents=3))
library = SharedTaskLibrary(P, M, SMALL_CONFIG, agents=agents)
feed(library, random_walk_stream(P, agents, 0, 40, seed=int(sys.argv[4])))
os.replace = stalled_replace
library.save(sys.argv[1])
"""


def _killed_save(path, seed: int) -> str:
    """Start a save of ``path`` in a child, SIGKILL it before its rename; its temporary file."""
    child_env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", STALLED_SAVE, str(path), TESTS, ROOT, str(seed)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=child_env,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("R "), f"child ended early: {proc.stderr.read()}"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return line.split(maxsplit=1)[1].strip()


def test_the_next_save_removes_the_temporaries_of_killed_saves(tmp_path, tables, stream) -> None:
    import fcntl

    library = grown(tables, stream, steps=60)
    path = tmp_path / "lib.bin"
    library.save(path)
    before = path.read_bytes()
    first = _killed_save(path, 1)  # left its complete, unrenamed temporary file
    assert os.path.dirname(first) == str(tmp_path) and os.path.exists(first)
    assert os.path.basename(first).startswith(".library-lib.bin.") and first.endswith(".tmp")
    second = _killed_save(path, 2)  # a killed save also removes the stale ones before it
    assert not os.path.exists(first) and os.path.exists(second)
    assert sorted(os.listdir(tmp_path)) == sorted([os.path.basename(second), "lib.bin"])
    assert path.read_bytes() == before  # the checkpoint is the previous one
    legacy = tmp_path / ".library-k2j4x9qa.tmp"  # a killed save of an earlier version
    legacy.write_bytes(b"partial")
    live = tmp_path / ".library-other.bin.x1y2z3.tmp"  # a save in progress (it holds the lock)
    handle = open(live, "wb")
    fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
    try:
        feed(library, stream[60:70])
        library.save(path)
        assert sorted(os.listdir(tmp_path)) == [live.name, "lib.bin"]  # the save in progress stays
        assert load(path, tables).version == library.version
    finally:
        handle.close()  # that save ended (or died) without its rename: now stale
    library.save(path)
    assert sorted(os.listdir(tmp_path)) == ["lib.bin"]
    assert load(path, tables).version == library.version


# ----------------------------------------------------------------------------- continuation
def continue_after_reload(tmp_path, tables, stream, config, stop, total):
    passive, moves, agents = tables
    straight = SharedTaskLibrary(passive, moves, config, agents=agents)
    resumed = SharedTaskLibrary(passive, moves, config, agents=agents)
    path = tmp_path / "lib.bin"
    for t, step in enumerate(stream[:total]):
        for library in (straight, resumed):
            feed(library, [step])
        if t == stop - 1:
            resumed.save(path)
            resumed = SharedTaskLibrary.load(path, passive, moves, config)
        assert_snapshots_equal(snapshot(straight), snapshot(resumed), f"step {t}")
    return straight


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("stop", [101, 157])
def test_save_load_continue_equals_an_uninterrupted_library(
    tmp_path, tables, stream, name, stop
) -> None:
    library = continue_after_reload(tmp_path, tables, stream, CONFIGS[name], stop, stop + 120)
    if name.startswith("communities"):  # one subtask per room of the four
        assert library.n_subtasks(0) == 4 and len(library.view().layers) >= 2
    else:
        assert library.n_subtasks(0) >= 9 and len(library.view().layers) >= 3


@pytest.mark.parametrize("stop", [151, 228])
def test_save_load_continue_with_a_buffer(tmp_path, tables, stream, stop) -> None:
    config = OnlineConfig(genesis_factors=(3, 2), buffer_size=20)
    continue_after_reload(tmp_path, tables, stream, config, stop, stop + 40)


def full_loop(config, steps, seed=13):
    env = rooms_env(n_agents=3)
    foragers, libraries = make_foragers("online", env, seed, config=config)
    observations, _ = env.reset(seed=seed)
    return env, foragers, libraries, observations


@pytest.mark.parametrize("name", ["weights", "mixture"])
def test_save_load_continue_of_the_whole_run_is_bit_identical(tmp_path, name) -> None:
    config = CONFIGS[name]
    T = 300
    env, foragers, libraries, observations = full_loop(config, 2 * T)
    straight_log, _ = run_loop(env, foragers, libraries, observations, 2 * T)
    straight = libraries["forager_0"]

    env, foragers, libraries, observations = full_loop(config, T)
    first_log, observations = run_loop(env, foragers, libraries, observations, T)
    library = libraries["forager_0"]
    path = tmp_path / "lib.bin"
    library.save(path)
    env, foragers = copy.deepcopy(env), copy.deepcopy(foragers)  # the rest of the checkpoint
    base = env.unwrapped
    reloaded = SharedTaskLibrary.load(path, base.passive_dynamics(), base.layout.move_table, config)
    second_log, _ = run_loop(env, foragers, dict.fromkeys(foragers, reloaded), observations, T)
    assert first_log + second_log == straight_log
    assert_snapshots_equal(snapshot(straight), snapshot(reloaded))
