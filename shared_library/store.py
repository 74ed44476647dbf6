"""Checkpoints of a SharedTaskLibrary: atomic, checksummed, schema-versioned files.

File layout::

    magic b"MLMDPLIB" (8 bytes) | SHA-256 of everything after it (32) | header length (8, little
    endian) | JSON header (schema version, config, members, counters, birth-rule state,
    provenance) | .npz payload (seen states, visit counts, buffers, factors D_l, W_l and, from
    schema 3, the environment: passive dynamics as CSR arrays and the move table)

A file is written to a temporary file in the same folder (``.library-<name>.<random>.tmp``,
locked while it is written), fsynced and renamed over the target, so a crash leaves either the
previous checkpoint or the new one. A save first removes the temporary files of earlier saves of
the same folder that were killed before their rename (those no live writer holds locked).
Loading checks the magic tag, the checksum, the header and the schema, then the content field by
field (types, ranges, lengths and the consistency of the counters, the map, the members and the
factors: a re-checksummed edit is refused by :func:`validate_content` with a ValueError naming
the field, what was expected and what the file holds) before anything is built; nothing
half-built is ever returned. Schema 3 files hold their environment, so ``load(path)`` alone
works; schema 2 files (no environment) load when the caller passes the dynamics and move table
they were grown on.

This module is the persistence half of :class:`shared_library.SharedTaskLibrary`: it reads and
restores the library's private state.
"""

from __future__ import annotations

import glob
import hashlib
import io
import json
import os
import tempfile
import time
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from mlmdp_marl.agents.config import LEGACY_FORAGER_SETTINGS, ForagerConfig, split_settings
from mlmdp_marl.online import FactorPair, OnlineConfig, build_base_layer

if TYPE_CHECKING:
    from shared_library.library import SharedTaskLibrary

try:
    import fcntl
except ImportError:  # Windows: temporary files are not locked
    fcntl = None
_CAN_LOCK = fcntl is not None

__all__ = [
    "MAGIC",
    "SCHEMA_VERSION",
    "SUPPORTED_SCHEMAS",
    "load",
    "remove_stale_temporaries",
    "save",
    "validate_content",
]

SCHEMA_VERSION = 3
"""2: the NMF memo (target digest, factor shape, stalled) per layer; 3: the environment
(passive dynamics and move table) in the payload."""
SUPPORTED_SCHEMAS = (2, 3)
LEGACY_SETTINGS = {"subtask_partition": "none"}
"""Settings added after a checkpoint schema, with the value in effect before they existed (a
file without ``subtask_partition`` was grown by the birth blocks, the default then)."""
MAGIC = b"MLMDPLIB"
_ENVIRONMENT_ARRAYS = ("passive_indptr", "passive_indices", "passive_data", "move_table")
_OTHER_DYNAMICS = (
    "passive_dynamics do not match the saved library's: it was grown on another environment's "
    "dynamics"
)
_REQUIRED_KEYS = frozenset(
    {
        "schema_version",
        "config",
        "n_states",
        "passive_sha256",
        "agents",
        "n_modelled",
        "subtask_counts",
        "genesis_counter",
        "creators",
        "users",
        "step",
        "last_rebuild",
        "last_nmf",
        "nmf_wait",
        "last_higher",
        "version",
        "factor_layers",
        "model_layers",
        "nmf_memo",
    }
)


# ----------------------------------------------------------------------------- save
def save(
    library: SharedTaskLibrary, path: str | os.PathLike, *, forager_configs: dict | None = None
) -> None:
    """Write ``library`` to ``path`` atomically (see the module docstring for the layout).

    Raises:
        ValueError: records are pending (``commit()`` them first), the library has a
            diagnostic factor filter, or ``forager_configs`` names a forager that is not a
            member.
        TypeError: a ``forager_configs`` value that is not a ForagerConfig.
    """
    if library._pending:
        raise ValueError("commit() the pending records before save()")
    if library._factor_filters:
        raise ValueError(
            "a library with diagnostic factor filters (add_factor_filter) cannot be saved: a "
            "rule is code, not data; save one without them"
        )
    configs = dict(library.forager_configs if forager_configs is None else forager_configs)
    for agent, config in configs.items():
        if agent not in library._agents:
            raise ValueError(
                f"forager_configs names {agent!r}, not a member; members: {library._agents}"
            )
        if not isinstance(config, ForagerConfig):
            raise TypeError(
                f"forager_configs[{agent!r}] must be a ForagerConfig; got {type(config).__name__}"
            )
    header = _header(library)
    header["forager_configs"] = {a: configs[a].to_dict() for a in sorted(configs)}
    buffer = io.BytesIO()
    np.savez(buffer, **_arrays(library))
    header_bytes = json.dumps(header, sort_keys=True).encode()
    body = len(header_bytes).to_bytes(8, "little") + header_bytes + buffer.getvalue()
    _write_atomic(path, MAGIC + hashlib.sha256(body).digest() + body)


def _write_atomic(path: str | os.PathLike, blob: bytes) -> None:
    """Temporary file in the target's folder (locked while written), fsync, rename, fsync of
    the folder; the stale temporary files of killed saves in that folder are removed first."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    remove_stale_temporaries(folder)
    handle, tmp = _locked_temporary(folder, f"{_TEMPORARY_PREFIX}{os.path.basename(path)}.")
    try:
        with handle:  # the lock is released when the handle closes (or its process dies)
            handle.write(blob)
            handle.flush()
            os.fsync(handle.fileno())
            if _CAN_LOCK:  # renamed while locked, so no cleaner takes it for stale
                os.replace(tmp, path)
        if not _CAN_LOCK:  # (Windows renames no open file)
            os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


_TEMPORARY_PREFIX = ".library-"
_TEMPORARY_SUFFIX = ".tmp"
UNLOCKED_STALE_AFTER = 3600.0
"""Seconds after which a temporary file is stale where files cannot be locked (no ``fcntl``)."""


def _locked_temporary(folder: str, prefix: str):
    """A new temporary file in ``folder``, open for writing and locked: (handle, path).

    Between its creation and the lock a cleaner may take it for stale and remove it; then the
    path no longer names the open file, and another is made."""
    while True:
        fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=_TEMPORARY_SUFFIX, dir=folder)
        handle = os.fdopen(fd, "wb")
        try:
            _lock(fd, blocking=True)
            if os.path.samestat(os.fstat(fd), os.stat(tmp)):
                return handle, tmp
        except FileNotFoundError:
            pass
        except BaseException:
            handle.close()
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        handle.close()


def _lock(fd: int, *, blocking: bool) -> bool:
    """An exclusive ``flock`` on ``fd``; False if another open file holds one (non-blocking).
    Without ``fcntl`` (Windows) nothing is locked and the answer is True."""
    if fcntl is None:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    return True


def remove_stale_temporaries(folder: str | os.PathLike) -> list[str]:
    """Remove the temporary files (``.library-*.tmp``) that killed saves left in ``folder``.

    A save holds an exclusive lock on its temporary file until the rename, and a killed
    process's locks are released, so a temporary file that can be locked belongs to no live
    save: it is stale and removed. A file that is locked (a save in progress, in this process
    or another) is left alone. Where files cannot be locked (no ``fcntl``), a temporary file is
    stale once it is :data:`UNLOCKED_STALE_AFTER` seconds old. Errors (a file removed by
    someone else meanwhile, no permission) are ignored: cleaning never fails a save.

    Returns:
        the paths removed.
    """
    removed = []
    pattern = os.path.join(
        glob.escape(os.fspath(folder)), f"{_TEMPORARY_PREFIX}*{_TEMPORARY_SUFFIX}"
    )
    for candidate in glob.glob(pattern):
        try:
            fd = os.open(candidate, os.O_RDONLY)
        except OSError:
            continue
        try:
            if _stale(fd, candidate):
                os.unlink(candidate)
                removed.append(candidate)
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed


def _stale(fd: int, path: str) -> bool:
    if not _CAN_LOCK:
        return time.time() - os.stat(path).st_mtime > UNLOCKED_STALE_AFTER
    if not _lock(fd, blocking=False):
        return False  # a save is writing it
    # locked by us now: still the same file (not renamed into place meanwhile)?
    return os.path.exists(path) and os.path.samestat(os.fstat(fd), os.stat(path))


def _arrays(library: SharedTaskLibrary) -> dict[str, np.ndarray]:
    passive = library._passive
    arrays = {
        "seen": np.array(library._seen, dtype=np.int64),
        "shared_counts": library._shared_counts,
        "buffer": np.fromiter(library._buffer or (), dtype=np.int64),
        "buffer_at_build": (
            library._buffer_at_build
            if library._buffer_at_build is not None
            else np.zeros(0, dtype=np.int64)
        ),
        "passive_indptr": passive.indptr,
        "passive_indices": passive.indices,
        "passive_data": passive.data,
        "move_table": library._moves,
    }
    for layer, factors in enumerate(library._factors):
        if factors is not None:
            arrays[f"D{layer}"] = factors.subtask_factor
            arrays[f"W{layer}"] = factors.mixing_factor
    return arrays


def _header(library: SharedTaskLibrary) -> dict:
    birth = library._birth
    return {
        "schema_version": SCHEMA_VERSION,
        "config": library.config.to_dict(),
        "n_states": library.n_states,
        "passive_sha256": _sha256_csr(library._passive),
        "agents": list(library._agents),
        "map_only": sorted(library._map_only),
        "n_modelled": library._n_modelled,
        "subtask_counts": list(library._subtask_counts),
        "genesis_counter": [birth.count, *library._higher_counter][: len(library._subtask_counts)],
        **library._provenance.to_state(),
        "step": library._step,
        "last_rebuild": library._last_rebuild,
        "last_nmf": library._last_nmf,
        "nmf_wait": library._nmf_wait,
        "last_higher": library._last_higher,
        "version": library.version,
        "factor_layers": [i for i, f in enumerate(library._factors) if f is not None],
        "model_layers": len(library._layers),
        "has_buffer_at_build": library._buffer_at_build is not None,
        "subtask_rooms_sha256": _sha256_array(library._rooms),
        **birth.to_state(),
        "partition": [None if p is None else p.tolist() for p in library._partition],
        "nmf_memo": [
            None if m is None else {"digest": m[0], "shape": list(m[1]), "stalled": m[2]}
            for m in library._nmf_memo
        ],
    }


# ----------------------------------------------------------------------------- load
def load(
    cls: type[SharedTaskLibrary],
    path: str | os.PathLike,
    passive_dynamics: object = None,
    move_table: object = None,
    config: OnlineConfig | None = None,
    *,
    subtask_rooms: object = None,
) -> SharedTaskLibrary:
    """Read a library written by :func:`save` (see ``SharedTaskLibrary.load``)."""
    name = repr(os.fspath(path))
    header, payload = _read(path, name)
    try:
        # a setting the file does not name was not there when it was written: what was in
        # effect then (a TypeError below if the config is no dict)
        saved = {**LEGACY_SETTINGS, **header["config"]}
        if header.get("schema_version", 0) < 3:  # the combined settings of library and foragers
            saved_config, legacy_forager = split_settings(
                {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()},
                legacy=True,
            )
        else:
            saved_config = OnlineConfig.from_dict(saved)
    except (TypeError, ValueError, AttributeError) as error:
        raise ValueError(f"{name} holds an invalid config: {error}") from error
    if config is not None and config != saved_config:
        raise ValueError(
            f"config does not match the saved library: saved {saved_config}, given {config}"
        )
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OSError) as error:
        raise ValueError(f"{name} has a malformed library payload: {error!r}") from error
    if header["schema_version"] >= 3:
        stored_passive, stored_moves = _environment(name, header, arrays)
    if sp.issparse(passive_dynamics) and header["passive_sha256"] != _sha256_csr(
        sp.csr_array(passive_dynamics, dtype=np.float64)
    ):
        raise ValueError(_OTHER_DYNAMICS)
    if header["schema_version"] < 3:
        if passive_dynamics is None or move_table is None:
            raise ValueError(
                f"{name} is a schema-{header['schema_version']} library file, which does not "
                "hold the environment: pass passive_dynamics= and move_table= (those it was "
                "grown on) to load it"
            )
    else:
        if move_table is not None:
            _check_moves(move_table, stored_moves)
        if passive_dynamics is None:
            passive_dynamics = stored_passive
        if move_table is None:
            move_table = stored_moves
    n_env = passive_dynamics.shape[0] if sp.issparse(passive_dynamics) else None
    validate_content(
        header,
        arrays,
        saved_config,
        n_states=n_env,
        subtask_rooms=None if subtask_rooms is None else np.asarray(subtask_rooms),
        name=name,
    )
    library = cls(
        passive_dynamics,
        move_table,
        saved_config,
        agents=header["agents"],
        subtask_rooms=subtask_rooms,
    )
    if _sha256_csr(library._passive) != header["passive_sha256"]:
        raise ValueError(_OTHER_DYNAMICS)
    if header.get("subtask_rooms_sha256") != _sha256_array(library._rooms):
        raise ValueError(
            "subtask_rooms do not match the saved library's (given rooms or their absence)"
        )
    try:
        _restore(library, header, arrays)
    except (KeyError, TypeError, AttributeError, IndexError, OSError) as error:
        raise ValueError(f"{name} has a malformed library payload: {error!r}") from error
    try:
        library.forager_configs = {
            agent: ForagerConfig.from_dict(
                {
                    **LEGACY_FORAGER_SETTINGS,
                    **{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()},
                }
            )
            for agent, values in header.get("forager_configs", {}).items()
        }
        if header["schema_version"] < 3:  # one combined config: every member's behaviour
            library.forager_configs = {
                agent: legacy_forager for agent in library._agents if agent not in library._map_only
            }
    except (TypeError, ValueError, AttributeError) as error:
        raise ValueError(f"{name} holds an invalid forager config: {error}") from error
    if any(agent not in library._agents for agent in library.forager_configs):
        raise ValueError(f"{name} holds a forager config of a forager that is not a member")
    return library


def _read(path: str | os.PathLike, name: str) -> tuple[dict, bytes]:
    """(header, npz payload) of a checked file: magic, checksum, framing, keys, schema."""
    with open(path, "rb") as handle:
        blob = handle.read()
    digest_end = len(MAGIC) + 32
    if len(blob) < digest_end + 8 or not blob.startswith(MAGIC):
        raise ValueError(f"{name} is not a mlmdp-marl library file")
    body = blob[digest_end:]
    if hashlib.sha256(body).digest() != blob[len(MAGIC) : digest_end]:
        raise ValueError(f"{name} is truncated or corrupted (checksum mismatch)")
    size = int.from_bytes(body[:8], "little")
    if 8 + size > len(body):
        raise ValueError(f"{name} is truncated (header incomplete)")
    try:
        header = json.loads(body[8 : 8 + size])
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{name} has a corrupted header") from error
    if not isinstance(header, dict) or not _REQUIRED_KEYS <= set(header):
        raise ValueError(f"{name} has a malformed header (not a library header)")
    version = header.get("schema_version")
    if type(version) is not int or version not in SUPPORTED_SCHEMAS:
        raise ValueError(
            f"library schema version {version!r} is not supported (expected one of "
            f"{', '.join(map(str, SUPPORTED_SCHEMAS))})"
        )
    return header, body[8 + size :]


def _environment(name: str, header: dict, arrays: dict) -> tuple[sp.csr_array, np.ndarray]:
    """The passive dynamics and move table a schema-3 file holds (checked against its header)."""
    for key in _ENVIRONMENT_ARRAYS:
        if key not in arrays:
            raise ValueError(f"{name} has a malformed library payload: no {key} array")
    n = header["n_states"]
    indptr = arrays["passive_indptr"]
    if type(n) is not int or n < 1:
        raise ValueError(f"{name} holds an invalid n_states: expected an int >= 1; got {n!r}")
    if indptr.ndim != 1 or indptr.size != n + 1:
        raise ValueError(
            f"{name} holds an invalid n_states: expected {max(indptr.size - 1, 0)} (the states "
            f"of the stored passive dynamics); got {n}"
        )
    try:
        passive = sp.csr_array(
            (arrays["passive_data"], arrays["passive_indices"], indptr), shape=(n, n)
        )
    except (TypeError, ValueError, IndexError) as error:
        raise ValueError(f"{name} has a malformed library payload: {error}") from error
    if _sha256_csr(passive) != header["passive_sha256"]:
        raise ValueError(
            f"{name} has a malformed library payload: the stored passive dynamics do not match "
            "the header's digest"
        )
    moves = np.array(arrays["move_table"])
    if moves.ndim != 2 or moves.shape[0] != n:
        raise ValueError(
            f"{name} holds an invalid move_table: expected shape ({n}, n_actions); got "
            f"{moves.shape}"
        )
    return passive, moves


def _check_moves(move_table: object, stored: np.ndarray) -> None:
    given = np.asarray(move_table)
    if given.shape != stored.shape or not np.array_equal(given, stored):
        raise ValueError(
            f"move_table does not match the saved library's: saved {stored.dtype} "
            f"{stored.shape}, given {given.dtype} {given.shape} (another environment's moves)"
        )


def _restore(library: SharedTaskLibrary, header: dict, arrays) -> None:
    """Put the checkpoint's state into a freshly built ``library`` (same config and members)."""
    seen = arrays["seen"]
    library._seen = [int(s) for s in seen]
    for state in library._seen:
        library._is_seen[state] = 1
    library._shared_counts = np.array(arrays["shared_counts"], dtype=np.float64)
    if library._buffer is not None:
        library._buffer.extend(int(s) for s in arrays["buffer"])
        if header.get("has_buffer_at_build"):
            library._buffer_at_build = np.array(arrays["buffer_at_build"], dtype=np.int64)
    library._subtask_counts = list(header["subtask_counts"])
    counter = list(header["genesis_counter"])
    library._provenance.load_state(header)
    library._map_only = set(header.get("map_only", []))
    birth = library._birth
    birth.load_state(header)
    if counter:
        birth.count = counter[0]
        library._higher_counter = counter[1:]
    for layer in header["factor_layers"]:
        library._factors[layer] = FactorPair(
            np.array(arrays[f"D{layer}"]), np.array(arrays[f"W{layer}"])
        )
    library._nmf_memo = _parse_nmf_memo(header["nmf_memo"], len(library._nmf_memo))
    cells = header.get("partition")  # subtask_partition: the cells of the last seeding
    if cells is not None:
        if not isinstance(cells, list) or len(cells) != len(library._partition):
            raise TypeError(f"partition must be a list of {len(library._partition)} entries")
        library._partition = [
            None if entry is None else np.array(entry, dtype=np.int64) for entry in cells
        ]
    library._step = header["step"]
    library._last_rebuild = header["last_rebuild"]
    library._last_nmf = header["last_nmf"]
    library._nmf_wait = header["nmf_wait"]
    library._n_modelled = header["n_modelled"]
    if library._n_modelled:
        base = build_base_layer(
            library._passive,
            np.array(library._seen[: library._n_modelled], dtype=np.int64),
            library.config,
        )
        library._build_higher([base], saved_layers=header["model_layers"])
    library._last_higher = header["last_higher"]
    library.version = header["version"]


# ----------------------------------------------------------------------------- content checks
def validate_content(
    header: dict,
    arrays: dict,
    config: OnlineConfig,
    *,
    n_states: int | None = None,
    subtask_rooms: np.ndarray | None = None,
    name: str = "the checkpoint",
) -> None:
    """Check a checkpoint's content, field by field, before anything is built from it.

    Every header field and payload array is checked for its type, its range and its
    consistency with the others as :func:`save` writes them: ``n_states`` with the environment,
    the members and the names in ``map_only``, ``creators``, ``users``, ``visited``,
    ``forager_new``, ``block_found`` and ``forager_configs``; the map (``seen``: distinct states;
    ``n_modelled`` <= the seen states; ``shared_counts``: finite, >= 0, zero off the map;
    ``buffer`` and ``buffer_at_build``: seen states, no longer than ``buffer_size``); the
    counters (``subtask_counts``, ``genesis_counter`` and the births they imply, ``creators``
    and ``users`` one per subtask, ``birth_states``, ``room_order``); the schedule (``step``,
    ``version``, ``last_rebuild``, ``last_nmf``, ``last_higher``, ``nmf_wait``); and the model
    (``model_layers``, ``factor_layers``, ``nmf_memo``, each ``D``/``W`` finite, >= 0 and of
    the shape its layer has).

    Args:
        header: the checkpoint's JSON header (magic, checksum and schema already checked).
        arrays: its payload arrays by name.
        config: the library config it holds (already parsed).
        n_states: the environment's states, if known (the dynamics it is loaded with).
        subtask_rooms: the room labels it is loaded with, if any.
        name: how messages name the file.

    Raises:
        ValueError: the first field that is not what a saved library holds, naming the field,
            what was expected and what the file holds.
    """
    fields = _Fields(name, header, arrays)
    n = fields.integer("n_states", low=1)
    if n_states is not None and n != n_states:
        raise fields.fail("n_states", f"{n_states} (the states of the passive dynamics)", n)
    n_genesis = config.n_layers - 1
    factors = config.genesis_factors
    agents = fields.names("agents", header["agents"], distinct=True)
    map_only = fields.names("map_only", header.get("map_only", []), allowed=agents)
    full = [a for a in agents if a not in map_only]
    # the map
    seen = fields.states("seen", n)
    values, first = np.unique(seen, return_index=True)
    if values.size != seen.size:
        again = int(np.setdiff1d(np.arange(seen.size), first)[0])
        raise fields.fail("seen", "distinct states", f"{seen[again]} again at index {again}")
    is_seen = np.zeros(n, dtype=bool)
    is_seen[seen] = True
    n_modelled = fields.integer("n_modelled", low=0, high=seen.size, what="the seen states")
    counts = fields.array("shared_counts", kind="f", shape=(n,))
    fields.finite_nonnegative("shared_counts", counts)
    off_map = np.flatnonzero((counts != 0) & ~is_seen)
    if off_map.size:
        raise fields.fail(
            "shared_counts",
            "zero on states not seen",
            f"{counts[off_map[0]].item()!r} at {off_map[0]}",
        )
    limit = config.buffer_size or 0
    buffer = fields.states("buffer", n, on=is_seen)
    if buffer.size > limit:
        raise fields.fail("buffer", f"at most {limit} states (buffer_size)", buffer.size)
    has_built = header.get("has_buffer_at_build", False)
    if not isinstance(has_built, bool) or (has_built and not limit):
        raise fields.fail(
            "has_buffer_at_build", "a bool (False without a buffer_size)", repr(has_built)
        )
    if has_built:
        built = fields.states("buffer_at_build", n, on=is_seen)
        if built.size > limit:
            raise fields.fail("buffer_at_build", f"at most {limit} states", built.size)
    # the counters
    subtasks = fields.int_list("subtask_counts", header["subtask_counts"], n_genesis, low=0)
    counter = fields.int_list("genesis_counter", header["genesis_counter"], n_genesis, low=0)
    for layer, value in enumerate(counter):
        if value >= factors[layer]:
            raise fields.fail(
                f"genesis_counter[{layer}]", f"an int in [0, {factors[layer]}) (k^{layer})", value
            )
    for layer in range(1, n_genesis):
        implied = factors[layer] * subtasks[layer] + counter[layer]
        if subtasks[layer - 1] != implied:
            raise fields.fail(
                f"subtask_counts[{layer - 1}]",
                f"{implied} (k^{layer} x subtask_counts[{layer}] + genesis_counter[{layer}])",
                subtasks[layer - 1],
            )
    rooms = subtask_rooms is not None or header.get("subtask_rooms_sha256") is not None
    if (
        n_genesis
        and not rooms
        and config.birth_scope in ("library", "creator", "creator_block")
        and config.subtask_partition != "communities"  # births from the map's communities
        and subtasks[0] * factors[0] + counter[0] != seen.size
    ):
        raise fields.fail(
            "seen",
            f"{subtasks[0] * factors[0] + counter[0]} states (every discovery: k^0 x "
            "subtask_counts[0] + genesis_counter[0])",
            f"{seen.size} states",
        )
    creators = header["creators"]
    if not isinstance(creators, list) or len(creators) != n_genesis:
        raise fields.fail(
            "creators", f"a list of {n_genesis} lists (one per layer)", _length(creators)
        )
    for layer, names in enumerate(creators):
        field = f"creators[{layer}]"
        fields.names(field, names, allowed=full, length=subtasks[layer], who="full members")
    users = header["users"]
    n_users = subtasks[0] if n_genesis else 0
    if not isinstance(users, list) or len(users) != n_users:
        raise fields.fail("users", f"a list of {n_users} lists (one per subtask)", _length(users))
    for index, names in enumerate(users):
        fields.names(f"users[{index}]", names, allowed=full, who="full members")
    # the schedule
    step = fields.integer("step", low=0)
    fields.integer("version", low=0, high=step, what="step")
    last_rebuild = fields.integer("last_rebuild", high=step, what="step")
    if last_rebuild < 0 and last_rebuild != _NEVER:
        raise fields.fail("last_rebuild", f"an int in [0, step] or {_NEVER} (never)", last_rebuild)
    fields.integer("last_nmf", low=0, high=step, what="step")
    fields.integer("last_higher", low=0, high=step, what="step")
    low, high = sorted((config.nmf_interval, config.nmf_interval_max))
    fields.integer("nmf_wait", low=low, high=high, what="nmf_interval_max")
    # the model
    model_layers = fields.integer("model_layers", low=0, high=config.n_layers, what="n_layers")
    if (model_layers > 0) != (n_modelled > 0):
        raise fields.fail(
            "model_layers",
            f"{'>= 1' if n_modelled else '0'} (n_modelled {n_modelled})",
            model_layers,
        )
    factor_layers = header["factor_layers"]
    if (
        not isinstance(factor_layers, list)
        or factor_layers != list(range(len(factor_layers)))
        or len(factor_layers) > n_genesis
        or len(factor_layers) < model_layers - 1
    ):
        raise fields.fail(
            "factor_layers",
            f"[0, 1, ...]: at least model_layers - 1 = {model_layers - 1}, at most {n_genesis}",
            _short(factor_layers),
        )
    if config.subtask_partition == "communities" and not rooms and n_genesis:
        # births come from the map's cells at a build, just before layer 0's factors grow
        built = fields.array("D0", kind="f", ndim=2).shape[1] if 0 in factor_layers else 0
        if subtasks[0] != built or counter[0] != 0:
            raise fields.fail(
                "subtask_counts[0]",
                f"{built} (the columns of D0: community cells are born at a build) with "
                "genesis_counter[0] 0",
                f"{subtasks[0]} with genesis_counter[0] {counter[0]}",
            )
    rows = n_modelled
    for layer in factor_layers:
        D = fields.array(f"D{layer}", kind="f", ndim=2)
        W = fields.array(f"W{layer}", kind="f", ndim=2)
        if D.shape[0] != rows or D.shape[1] > subtasks[layer]:
            below = "n_modelled" if layer == 0 else f"the subtasks of D{layer - 1}"
            raise fields.fail(
                f"D{layer}",
                f"shape ({rows}, <= {subtasks[layer]}): {below} x at most subtask_counts[{layer}]",
                f"shape {D.shape}",
            )
        if layer < model_layers - 1 and D.shape[1] < 1:
            raise fields.fail(
                f"D{layer}", "at least one subtask (a layer is built on it)", f"shape {D.shape}"
            )
        if W.shape != D.shape[::-1]:
            raise fields.fail(
                f"W{layer}", f"shape {D.shape[::-1]} (D{layer} transposed)", f"shape {W.shape}"
            )
        fields.finite_nonnegative(f"D{layer}", D)
        fields.finite_nonnegative(f"W{layer}", W)
        rows = D.shape[1]
    try:
        _parse_nmf_memo(header["nmf_memo"], n_genesis)
    except TypeError as error:
        raise fields.fail(
            "nmf_memo", f"{n_genesis} entries of None or a memo", str(error)
        ) from None

    # the birth rule's state
    def forager_states(name: str) -> None:
        """``header[name]``: a dict of full member -> state list."""
        value = header.get(name, {})
        if not isinstance(value, dict):
            raise fields.fail(name, "a dict of forager -> states", _short(value))
        fields.names(name, list(value), allowed=full, who="full members")
        for agent, states in value.items():
            fields.state_list(f"{name}[{agent!r}]", states, n)

    forager_states("visited")
    block_rule = config.birth_scope in ("creator", "creator_block", "forager", "visits") and (
        config.subtask_partition != "communities"  # the map's cells, not blocks, make subtasks
    )
    births = header.get("birth_states", [])
    if not isinstance(births, list) or (
        block_rule and not rooms and n_genesis and len(births) != subtasks[0]
    ):
        expected = f"a list of {subtasks[0] if n_genesis else 0} state lists (one per subtask)"
        raise fields.fail("birth_states", expected, _length(births))
    for index, block in enumerate(births):
        fields.state_list(f"birth_states[{index}]", block, n)
    forager_states("forager_new")
    block = header.get("block_found", [])
    if not isinstance(block, list) or not all(
        isinstance(pair, list) and len(pair) == 2 for pair in block
    ):
        raise fields.fail("block_found", "a list of [state, forager] pairs", _short(block))
    fields.state_list("block_found", [pair[0] for pair in block], n)
    fields.names("block_found", [pair[1] for pair in block], allowed=full, who="full members")
    found = header.get("cell_found", [])  # community cells: each state's first finder
    if not isinstance(found, list) or not all(
        isinstance(pair, list) and len(pair) == 2 for pair in found
    ):
        raise fields.fail("cell_found", "a list of [state, forager] pairs", _short(found))
    fields.state_list("cell_found", [pair[0] for pair in found], n)
    if len({pair[0] for pair in found}) != len(found):
        raise fields.fail("cell_found", "distinct states (each found first once)", _short(found))
    fields.names("cell_found", [pair[1] for pair in found], allowed=full, who="full members")
    order = header.get("room_order", [])
    labels = None if subtask_rooms is None else set(np.unique(subtask_rooms).tolist())
    if (
        not isinstance(order, list)
        or not all(type(x) is int and x >= 0 for x in order)
        or len(set(order)) != len(order)
        or (labels is not None and (len(order) != subtasks[0] or not set(order) <= labels))
    ):
        raise fields.fail(
            "room_order", "distinct room labels, one per layer-0 subtask", _short(order)
        )
    configs = header.get("forager_configs", {})
    if not isinstance(configs, dict):
        raise fields.fail("forager_configs", "a dict of member -> ForagerConfig", _short(configs))
    fields.names("forager_configs", list(configs), allowed=agents)


_NEVER = -(10**9)
"""``last_rebuild`` of a library that never rebuilt."""


def _length(value: object) -> str:
    """A list as its length, anything else as its (short) repr."""
    return f"{len(value)} entries" if isinstance(value, list) else _short(value)


def _short(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Fields:
    """Checks of one checkpoint's fields; each failure a ValueError naming the field."""

    def __init__(self, name: str, header: dict, arrays: dict) -> None:
        self.name = name
        self.header = header
        self.arrays = arrays

    def fail(self, field: str, expected: str, got: object) -> ValueError:
        """``got``: a description (str), or a number."""
        return ValueError(f"{self.name} holds an invalid {field}: expected {expected}; got {got}")

    def integer(
        self, field: str, *, low: int | None = None, high: int | None = None, what: str = ""
    ) -> int:
        value = self.header[field]
        if (
            type(value) is not int
            or (low is not None and value < low)
            or (high is not None and value > high)
        ):
            if low is not None and high is not None:
                expected = f"an int in [{low}, {high}]" + (f" ({what})" if what else "")
            elif low is not None:
                expected = f"an int >= {low}"
            elif high is not None:
                expected = f"an int <= {high}" + (f" ({what})" if what else "")
            else:
                expected = "an int"
            raise self.fail(field, expected, _short(value))
        return value

    def int_list(self, field: str, value: object, length: int, *, low: int) -> list[int]:
        if (
            not isinstance(value, list)
            or len(value) != length
            or not all(type(x) is int and x >= low for x in value)
        ):
            raise self.fail(
                field, f"a list of {length} ints >= {low} (one per layer)", _short(value)
            )
        return value

    def names(
        self,
        field: str,
        value: object,
        *,
        allowed: list[str] | None = None,
        distinct: bool = False,
        length: int | None = None,
        who: str = "members",
    ) -> list[str]:
        if not isinstance(value, list) or not all(isinstance(x, str) and x for x in value):
            raise self.fail(field, "a list of forager names (non-empty str)", _short(value))
        if distinct and len(set(value)) != len(value):
            raise self.fail(field, "distinct forager names", _short(value))
        if length is not None and len(value) != length:
            raise self.fail(field, f"{length} names (one per subtask)", f"{len(value)} names")
        if allowed is not None:
            unknown = sorted(set(value) - set(allowed))
            if unknown:
                raise self.fail(
                    field, f"names of the {who} {allowed}", f"{unknown[0]!r} (not one of them)"
                )
        return value

    def state_list(self, field: str, value: object, n: int) -> None:
        if not isinstance(value, list) or not all(type(x) is int and 0 <= x < n for x in value):
            raise self.fail(field, f"a list of states (ints in [0, {n}))", _short(value))

    def array(
        self,
        field: str,
        *,
        kind: str,
        shape: tuple[int, ...] | None = None,
        ndim: int | None = None,
    ) -> np.ndarray:
        if field not in self.arrays:
            raise self.fail(field, "an array in the payload", "none")
        array = np.asarray(self.arrays[field])
        kinds = "iu" if kind == "i" else "iuf"
        if array.dtype.kind not in kinds:
            expected = "an integer array" if kind == "i" else "a float array"
            raise self.fail(field, expected, f"dtype {array.dtype}")
        if shape is not None and array.shape != shape:
            raise self.fail(field, f"shape {shape}", f"shape {array.shape}")
        if ndim is not None and array.ndim != ndim:
            raise self.fail(field, f"a {ndim}-D array", f"shape {array.shape}")
        return array

    def states(self, field: str, n: int, *, on: np.ndarray | None = None) -> np.ndarray:
        """A 1-D integer array of states (of the seen ones, with ``on``)."""
        array = self.array(field, kind="i", ndim=1)
        bad = np.flatnonzero((array < 0) | (array >= n))
        if bad.size:
            raise self.fail(
                field, f"states (ints in [0, {n}))", f"{array[bad[0]]} at index {bad[0]}"
            )
        if on is not None:
            off = np.flatnonzero(~on[array])
            if off.size:
                raise self.fail(
                    field, "states in seen", f"{array[off[0]]} (not seen) at index {off[0]}"
                )
        return array.astype(np.int64)

    def finite_nonnegative(self, field: str, array: np.ndarray) -> None:
        bad = np.flatnonzero(~np.isfinite(array) | (array < 0))
        if bad.size:
            where = np.unravel_index(bad[0], array.shape)
            at = where[0] if len(where) == 1 else tuple(int(i) for i in where)
            raise self.fail(field, "finite values >= 0", f"{array[where].item()!r} at {at}")


def _parse_nmf_memo(memo: object, n_layers: int) -> list:
    """The saved NMF memo: per layer None or (target digest, factor shape, stalled)."""
    if not isinstance(memo, list) or len(memo) != n_layers:
        raise TypeError(f"nmf_memo must be a list of {n_layers} entries; got {memo!r}")
    parsed = []
    for entry in memo:
        if entry is None:
            parsed.append(None)
            continue
        if not isinstance(entry, dict) or set(entry) != {"digest", "shape", "stalled"}:
            raise TypeError(f"malformed nmf_memo entry {entry!r}")
        digest, shape, stalled = entry["digest"], entry["shape"], entry["stalled"]
        if (
            not isinstance(digest, str)
            or len(digest) != 64
            or not isinstance(shape, list)
            or len(shape) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in shape)
            or not isinstance(stalled, bool)
        ):
            raise TypeError(f"malformed nmf_memo entry {entry!r}")
        parsed.append((digest, (shape[0], shape[1]), stalled))
    return parsed


def _sha256_array(values: np.ndarray | None) -> str | None:
    if values is None:
        return None
    return hashlib.sha256(np.ascontiguousarray(values, dtype=np.int64).tobytes()).hexdigest()


def _sha256_csr(matrix: sp.csr_array) -> str:
    digest = hashlib.sha256()
    for part in (matrix.indptr, matrix.indices, matrix.data):
        digest.update(np.ascontiguousarray(part).tobytes())
    return digest.hexdigest()
