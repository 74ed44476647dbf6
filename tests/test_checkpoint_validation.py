"""SharedTaskLibrary.load validates a checkpoint's content field by field.

Every case edits a saved checkpoint (its JSON header or an array of its payload), re-computes
the checksum, so the file passes the magic, checksum and schema checks, and expects ``load`` to
refuse it with a ValueError that names the field, what was expected and what the file holds,
before any library is built. The unedited re-checksummed files load (the helper is faithful).
"""

from __future__ import annotations

import hashlib
import io
import json

import numpy as np
import pytest
from library_fixtures import MAGIC, SMALL_CONFIG, env_tables, feed, random_walk_stream, rooms_env

from mlmdp_marl.experiments.ablations import room_labels
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary

CONFIGS = {  # the birth rules on Voronoi cells, given rooms, and the default community cells
    "library": SMALL_CONFIG,
    "buffer": OnlineConfig(
        genesis_factors=(3, 2), nmf_interval=20, buffer_size=40, subtask_partition="voronoi"
    ),
    **{
        scope: OnlineConfig(
            genesis_factors=(3, 2), nmf_interval=20, birth_scope=scope, subtask_partition="voronoi"
        )
        for scope in ("visits", "forager", "creator_block")
    },
    "rooms": OnlineConfig(genesis_factors=(3, 2), nmf_interval=20),
    "communities": OnlineConfig(genesis_factors=(3, 2), nmf_interval=20),
}


# ----------------------------------------------------------------------------- the helper
def split_checkpoint(blob: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, arrays) of a checkpoint's bytes (the documented layout)."""
    assert blob.startswith(MAGIC)
    start = len(MAGIC) + 32 + 8
    size = int.from_bytes(blob[start - 8 : start], "little")
    header = json.loads(blob[start : start + size])
    with np.load(io.BytesIO(blob[start + size :]), allow_pickle=False) as payload:
        arrays = {name: np.array(payload[name]) for name in payload.files}
    return header, arrays


def join_checkpoint(header: dict, arrays: dict[str, np.ndarray]) -> bytes:
    """A well-formed checkpoint (magic, correct SHA-256, framing) holding ``header``, ``arrays``."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    raw = json.dumps(header, sort_keys=True).encode()
    body = len(raw).to_bytes(8, "little") + raw + buffer.getvalue()
    return MAGIC + hashlib.sha256(body).digest() + body


def edited_checkpoint(source, target, edit) -> None:
    """Write to ``target`` the checkpoint at ``source`` after ``edit(header, arrays)`` (which
    changes them in place), re-checksummed: only a check of the content can refuse it."""
    header, arrays = split_checkpoint(source.read_bytes())
    edit(header, arrays)
    target.write_bytes(join_checkpoint(header, arrays))


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """name -> (path of a checkpoint grown with CONFIGS[name], load keyword arguments)."""
    env = rooms_env(n_agents=3)
    passive, moves, agents = env_tables(env)
    layout = env.unwrapped.layout
    starts = [layout.state_of(1, 1), layout.state_of(1, 9), layout.state_of(1, 13)]
    parts = [
        random_walk_stream(passive, [a], s, 150, seed=90 + i)
        for i, (a, s) in enumerate(zip(agents, starts, strict=True))
    ]
    stream = [sum(step, []) for step in zip(*parts, strict=True)]
    folder = tmp_path_factory.mktemp("checkpoints")
    out = {}
    for name, config in CONFIGS.items():
        kwargs = {"subtask_rooms": room_labels(layout)} if name == "rooms" else {}
        library = SharedTaskLibrary(passive, moves, config, agents=agents, **kwargs)
        feed(library, stream)
        assert library.n_subtasks(0) >= 3 and library.n_seen > library.n_subtasks(0)
        path = folder / f"{name}.bin"
        library.save(path)
        out[name] = (path, kwargs)
    return out


@pytest.fixture
def constructions(monkeypatch):
    calls = []
    original = SharedTaskLibrary.__init__

    def counting(self, *args, **kwargs):
        calls.append(1)
        original(self, *args, **kwargs)

    monkeypatch.setattr(SharedTaskLibrary, "__init__", counting)
    return calls


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_an_unedited_rechecksummed_checkpoint_loads(tmp_path, saved, name):
    path, kwargs = saved[name]
    copy = tmp_path / "copy.bin"
    edited_checkpoint(path, copy, lambda header, arrays: None)
    a, b = SharedTaskLibrary.load(path, **kwargs), SharedTaskLibrary.load(copy, **kwargs)
    assert a.version == b.version and a.n_seen == b.n_seen
    np.testing.assert_array_equal(a.view().shared_counts, b.view().shared_counts)


# ----------------------------------------------------------------------------- the edits
def header_set(field, value):
    def edit(header, arrays):
        header[field] = value

    return edit


def header_change(change):
    def edit(header, arrays):
        change(header)

    return edit


def array_set(field, change):
    def edit(header, arrays):
        arrays[field] = change(arrays[field].copy())

    return edit


def at(index, value):
    def change(array):
        array[index] = value
        return array

    return change


def unseen_state(header, arrays) -> int:
    return int(np.setdiff1d(np.arange(header["n_states"]), arrays["seen"])[0])


def seen_one_more(header, arrays):
    """One more seen state than the discoveries the counters record."""
    arrays["seen"] = np.append(arrays["seen"], unseen_state(header, arrays))


def count_off_map(header, arrays):
    arrays["shared_counts"][unseen_state(header, arrays)] = 1.0


def buffer_off_map(header, arrays):
    arrays["buffer"][0] = unseen_state(header, arrays)


def first_member(field):
    """The first entry of a forager -> value dict renamed to an unknown forager."""

    def edit(header, arrays):
        first = sorted(header[field])[0]
        header[field]["forager_9"] = header[field].pop(first)

    return edit


# (config, edit, the field named in the message, a fragment of what was received)
CASES = {
    # the environment and the members
    "n_states-wrong": ("library", header_set("n_states", 40), "n_states", "got 40"),
    "n_states-text": ("library", header_set("n_states", "39"), "n_states", "got '39'"),
    "agents-int": ("library", header_set("agents", 7), "agents", "got 7"),
    "agents-repeated": (
        "library",
        header_set("agents", ["forager_0", "forager_0", "forager_1"]),
        "agents",
        "forager_0",
    ),
    "agents-empty-name": ("library", header_set("agents", ["", "forager_1"]), "agents", "''"),
    "map_only-unknown": ("visits", header_set("map_only", ["forager_9"]), "map_only", "forager_9"),
    # the map
    "seen-minus-one": ("library", array_set("seen", at(-1, -1)), "seen", "-1 at index"),
    "seen-too-large": ("library", array_set("seen", at(0, 39)), "seen", "39 at index 0"),
    "seen-repeated": (
        "library",
        array_set("seen", lambda a: np.concatenate([a[:-1], a[:1]])),
        "seen",
        "again at index",
    ),
    "seen-float": ("library", array_set("seen", lambda a: a.astype(float)), "seen", "float64"),
    "seen-one-more": ("library", seen_one_more, "seen", "states"),
    "n_modelled-above-seen": ("library", header_set("n_modelled", 1000), "n_modelled", "1000"),
    "n_modelled-negative": ("library", header_set("n_modelled", -1), "n_modelled", "-1"),
    "shared_counts-nan": (
        "library",
        array_set("shared_counts", at(0, np.nan)),
        "shared_counts",
        "nan at 0",
    ),
    "shared_counts-inf": (
        "library",
        array_set("shared_counts", at(0, np.inf)),
        "shared_counts",
        "inf at 0",
    ),
    "shared_counts-negative": (
        "library",
        array_set("shared_counts", at(2, -3.0)),
        "shared_counts",
        "-3.0 at 2",
    ),
    "shared_counts-length": (
        "library",
        array_set("shared_counts", lambda a: a[:-1]),
        "shared_counts",
        "shape (38,)",
    ),
    "shared_counts-off-map": ("library", count_off_map, "shared_counts", "1.0 at"),
    "buffer-unseen": ("buffer", buffer_off_map, "buffer", "not seen"),
    "buffer-too-long": (
        "buffer",
        array_set("buffer", lambda a: np.concatenate([a, a])),
        "buffer",
        "got 80",
    ),
    "buffer-without-buffer_size": (
        "library",
        array_set("buffer", lambda a: np.array([0], dtype=np.int64)),
        "buffer",
        "got 1",
    ),
    "has_buffer_at_build-without-buffer_size": (
        "library",
        header_set("has_buffer_at_build", True),
        "has_buffer_at_build",
        "True",
    ),
    "buffer_at_build-minus-one": (
        "buffer",
        array_set("buffer_at_build", at(0, -1)),
        "buffer_at_build",
        "-1 at index 0",
    ),
    # the counters and the provenance
    "subtask_counts-length": (
        "library",
        header_change(lambda h: h["subtask_counts"].append(0)),
        "subtask_counts",
        "[",
    ),
    "subtask_counts-inconsistent": (
        "library",
        header_change(lambda h: h["subtask_counts"].__setitem__(1, h["subtask_counts"][1] + 1)),
        "subtask_counts[0]",
        "got",
    ),
    "subtask_counts-negative": (
        "library",
        header_change(lambda h: h["subtask_counts"].__setitem__(0, -1)),
        "subtask_counts",
        "-1",
    ),
    "genesis_counter-above-k": (
        "library",
        header_change(lambda h: h["genesis_counter"].__setitem__(0, 3)),
        "genesis_counter[0]",
        "got 3",
    ),
    "genesis_counter-text": (
        "library",
        header_set("genesis_counter", "0"),
        "genesis_counter",
        "'0'",
    ),
    "creators-unknown": (
        "library",
        header_change(lambda h: h["creators"][0].__setitem__(0, "forager_9")),
        "creators[0]",
        "forager_9",
    ),
    "creators-count": (
        "library",
        header_change(lambda h: h["creators"][0].pop()),
        "creators[0]",
        "names",
    ),
    "users-unknown": (
        "library",
        header_change(lambda h: h["users"][0].append("forager_9")),
        "users[0]",
        "forager_9",
    ),
    "users-count": ("library", header_change(lambda h: h["users"].pop()), "users", "11 entries"),
    "users-map-only-member": (
        "visits",
        header_change(
            lambda h: (h.__setitem__("map_only", ["forager_2"]), h["users"][0].append("forager_2"))
        ),
        "users[0]|creators[0]|visited|forager_new",
        "forager_2",
    ),
    # the schedule
    "step-text": ("library", header_set("step", "soon"), "step", "'soon'"),
    "step-negative": ("library", header_set("step", -1), "step", "-1"),
    "step-bool": ("library", header_set("step", True), "step", "True"),
    "version-above-step": ("library", header_set("version", 10**6), "version", "1000000"),
    "version-float": ("library", header_set("version", 3.0), "version", "3.0"),
    "last_rebuild-future": (
        "library",
        header_set("last_rebuild", 10**6),
        "last_rebuild",
        "1000000",
    ),
    "last_rebuild-negative": ("library", header_set("last_rebuild", -5), "last_rebuild", "-5"),
    "last_nmf-text": ("library", header_set("last_nmf", "x"), "last_nmf", "'x'"),
    "last_higher-future": ("library", header_set("last_higher", 10**6), "last_higher", "1000000"),
    "nmf_wait-zero": ("library", header_set("nmf_wait", 0), "nmf_wait", "got 0"),
    "nmf_wait-above-max": ("library", header_set("nmf_wait", 10**6), "nmf_wait", "1000000"),
    # the model
    "model_layers-above-n_layers": ("library", header_set("model_layers", 7), "model_layers", "7"),
    "model_layers-zero": ("library", header_set("model_layers", 0), "model_layers", "got 0"),
    "factor_layers-gap": ("library", header_set("factor_layers", [1]), "factor_layers", "[1]"),
    "factor_layers-text": ("library", header_set("factor_layers", "0"), "factor_layers", "'0'"),
    "D0-negative": ("library", array_set("D0", at((0, 0), -0.5)), "D0", "-0.5 at (0, 0)"),
    "D0-nan": ("library", array_set("D0", at((1, 0), np.nan)), "D0", "nan at (1, 0)"),
    "W1-negative": ("library", array_set("W1", at((0, 0), -1.0)), "W1", "-1.0 at (0, 0)"),
    "D0-rows": ("library", array_set("D0", lambda a: a[:-1]), "D0", "shape"),
    "D1-columns": (
        "library",
        array_set("D1", lambda a: np.hstack([a, a, a])),
        "D1",
        "shape",
    ),
    "W0-shape": ("library", array_set("W0", lambda a: a.T.copy()), "W0", "shape"),
    "D0-missing": ("library", lambda h, arrays: arrays.pop("D0"), "D0", "none"),
    "nmf_memo-malformed": (
        "library",
        header_set("nmf_memo", [{"digest": "x", "shape": [1, 1], "stalled": False}, None]),
        "nmf_memo",
        "digest",
    ),
    # the birth rules' state
    "visited-unknown": ("visits", first_member("visited"), "visited", "forager_9"),
    "visited-minus-one": (
        "visits",
        header_change(lambda h: h["visited"]["forager_0"].append(-1)),
        "visited['forager_0']",
        "-1",
    ),
    "birth_states-count": (
        "forager",
        header_change(lambda h: h["birth_states"].pop()),
        "birth_states",
        "entries",
    ),
    "birth_states-state": (
        "forager",
        header_change(lambda h: h["birth_states"][0].append(39)),
        "birth_states[0]",
        "39",
    ),
    "forager_new-unknown": (
        "forager",
        header_set("forager_new", {"forager_9": [0]}),
        "forager_new",
        "forager_9",
    ),
    "block_found-unknown": (
        "creator_block",
        header_set("block_found", [[0, "forager_9"]]),
        "block_found",
        "forager_9",
    ),
    "block_found-shape": (
        "creator_block",
        header_set("block_found", [[0]]),
        "block_found",
        "[[0]]",
    ),
    "room_order-repeated": (
        "rooms",
        header_change(lambda h: h["room_order"].__setitem__(1, h["room_order"][0])),
        "room_order",
        "[",
    ),
    "room_order-unknown-room": (
        "rooms",
        header_change(lambda h: h["room_order"].__setitem__(0, 99)),
        "room_order",
        "99",
    ),
    "forager_configs-unknown": (
        "library",
        header_set("forager_configs", {"forager_9": {}}),
        "forager_configs",
        "forager_9",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_an_edited_rechecksummed_checkpoint_is_refused_naming_the_field(
    tmp_path, saved, constructions, case
):
    config, edit, field, received = CASES[case]
    path, kwargs = saved[config]
    bad = tmp_path / "edited.bin"
    edited_checkpoint(path, bad, edit)
    before = bad.read_bytes()
    with pytest.raises(ValueError, match=r"holds an invalid") as caught:
        SharedTaskLibrary.load(bad, **kwargs)
    message = str(caught.value)
    assert "\n" not in message
    named = message.split(" holds an invalid ", 1)[1].split(":", 1)[0]
    assert any(named == option for option in field.split("|")), message
    assert "expected " in message and "; got " in message, message
    assert received in "got " + message.split("; got ", 1)[1], message
    assert constructions == []  # refused before anything was built
    assert bad.read_bytes() == before


def test_the_same_checks_apply_to_a_schema_2_file_loaded_with_its_tables(tmp_path, saved):
    path, _ = saved["library"]
    passive, moves, _ = env_tables(rooms_env(n_agents=3))

    def as_schema_2_with_a_bad_step(header, arrays):
        header["schema_version"] = 2
        for name in ("passive_indptr", "passive_indices", "passive_data", "move_table"):
            del arrays[name]

    good, bad = tmp_path / "good.bin", tmp_path / "bad.bin"
    edited_checkpoint(path, good, as_schema_2_with_a_bad_step)
    assert SharedTaskLibrary.load(good, passive, moves).n_seen > 0

    def also_bad_step(header, arrays):
        as_schema_2_with_a_bad_step(header, arrays)
        header["step"] = "soon"

    edited_checkpoint(path, bad, also_bad_step)
    with pytest.raises(ValueError, match=r"invalid step: expected an int >= 0; got 'soon'"):
        SharedTaskLibrary.load(bad, passive, moves)


# ----------------------------------------------------------------------------- records
def test_record_refuses_a_transition_no_action_makes_before_any_change():
    from library_fixtures import corridor_env

    from mlmdp_marl.experience import Experience

    passive, moves, agents = env_tables(corridor_env(n_states=300))
    library = SharedTaskLibrary(passive, moves, SMALL_CONFIG, agents=agents)
    library.record("forager_0", Experience(0, 1, 0.0))
    library.commit()
    version, seen = library.version, library.n_seen
    message = (
        r"experience\.state_next must be a state an action reaches from state 0 "
        r"\(one of \[0, 1\]\); got 227 from 'forager_0'"
    )
    for jump in (Experience(0, 227, 0.0), Experience(np.int64(0), np.int64(227), 0)):
        with pytest.raises(ValueError, match=message):
            library.record("forager_0", jump)
    with pytest.raises(ValueError, match="from state 5 .*got 7"):
        library.record("forager_0", Experience(5, 7, 0.0))
    assert library.commit() == version and library.n_seen == seen  # nothing was queued
    for step in (Experience(1, 1, 0.0), Experience(1, 2, 1.0), Experience(2, 1, 0.0)):
        library.record("forager_0", step)  # stay, right, left: moves
    library.commit()
    assert library.n_seen == 3


def test_a_checkpoint_from_before_subtask_partition_loads_with_the_rule_it_was_grown_by(tmp_path):
    """Files written before ``subtask_partition`` existed name no such setting: they load with
    "none" (the birth blocks they were grown by), not with today's default."""
    env = rooms_env(n_agents=1)
    passive, moves, agents = env_tables(env)
    config = OnlineConfig(genesis_factors=(3, 2), nmf_interval=20, subtask_partition="none")
    assert OnlineConfig().subtask_partition != "none"  # the default moved on
    library = SharedTaskLibrary(passive, moves, config, agents=agents)
    start = env.unwrapped.layout.state_of(1, 1)
    feed(library, random_walk_stream(passive, agents, start, 300, seed=4))
    path, old = tmp_path / "now.bin", tmp_path / "old.bin"
    library.save(path)

    def forget_the_setting(header, arrays):
        del header["config"]["subtask_partition"]

    edited_checkpoint(path, old, forget_the_setting)
    a, b = SharedTaskLibrary.load(path), SharedTaskLibrary.load(old)
    assert b.config == a.config == config
    stream = random_walk_stream(passive, agents, start, 200, seed=5)
    feed(a, stream)
    feed(b, stream)
    np.testing.assert_array_equal(a._factors[0].subtask_factor, b._factors[0].subtask_factor)
    assert a.version == b.version


def test_a_forager_config_saved_before_novelty_form_loads_with_raw_counts(tmp_path):
    """A saved forager config without ``novelty_form`` read raw counts: it loads with "count"
    and its own sharpness, not with today's default form."""
    from mlmdp_marl.agents.config import ForagerConfig

    env = rooms_env(n_agents=1)
    passive, moves, agents = env_tables(env)
    library = SharedTaskLibrary(passive, moves, SMALL_CONFIG, agents=agents)
    feed(library, random_walk_stream(passive, agents, 0, 60, seed=4))
    saved = ForagerConfig(novelty_form="count", novelty_sharpness=3.0)
    assert ForagerConfig().novelty_form != "count"  # the default moved on
    path, old = tmp_path / "now.bin", tmp_path / "old.bin"
    library.save(path, forager_configs={agents[0]: saved})

    def forget_the_setting(header, arrays):
        del header["forager_configs"][agents[0]]["novelty_form"]

    edited_checkpoint(path, old, forget_the_setting)
    assert SharedTaskLibrary.load(old).forager_configs == {agents[0]: saved}
    assert SharedTaskLibrary.load(path).forager_configs == {agents[0]: saved}
