"""Checkpoints of a SharedTaskLibrary: atomic, checksummed, schema-versioned files.

File layout::

    magic b"MLMDPLIB" (8 bytes) | SHA-256 of everything after it (32) | header length (8, little
    endian) | JSON header (schema version, config, members, counters, birth-rule state,
    provenance) | .npz payload (seen states, visit counts, buffers, factors D_l, W_l and, from
    schema 3, the environment: passive dynamics as CSR arrays and the move table)

A file is written to a temporary file in the same folder, fsynced and renamed over the target,
so a crash leaves either the previous checkpoint or the new one. Loading checks the magic tag,
the checksum, the header and the schema before anything is built; nothing half-built is ever
returned. Schema 3 files hold their environment, so ``load(path)`` alone works; schema 2 files
(no environment) load when the caller passes the dynamics and move table they were grown on.

This module is the persistence half of :class:`shared_library.SharedTaskLibrary`: it reads and
restores the library's private state.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from mlmdp_marl.agents.config import ForagerConfig, split_settings
from mlmdp_marl.online import FactorPair, OnlineConfig, build_base_layer

if TYPE_CHECKING:
    from shared_library.library import SharedTaskLibrary

__all__ = ["MAGIC", "SCHEMA_VERSION", "SUPPORTED_SCHEMAS", "load", "save"]

SCHEMA_VERSION = 3
"""2: the NMF memo (target digest, factor shape, stalled) per layer; 3: the environment
(passive dynamics and move table) in the payload."""
SUPPORTED_SCHEMAS = (2, 3)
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
        ValueError: records are pending (``commit()`` them first), or ``forager_configs``
            names a forager that is not a member.
        TypeError: a ``forager_configs`` value that is not a ForagerConfig.
    """
    if library._pending:
        raise ValueError("commit() the pending records before save()")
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
    """Temporary file in the target's folder, fsync, rename, fsync of the folder."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".library-", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(blob)
            handle.flush()
            os.fsync(handle.fileno())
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
        saved = header["config"]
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
        arrays = np.load(io.BytesIO(payload), allow_pickle=False)
        if header["schema_version"] >= 3:
            stored_passive, stored_moves = _environment(header, arrays)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OSError) as error:
        raise ValueError(f"{name} has a malformed library payload: {error!r}") from error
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
                {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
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


def _environment(header: dict, arrays) -> tuple[sp.csr_array, np.ndarray]:
    """The passive dynamics and move table a schema-3 file holds (checked against its header)."""
    n = header["n_states"]
    if type(n) is not int or n < 1:
        raise TypeError(f"n_states must be a positive int; got {n!r}")
    passive = sp.csr_array(
        (arrays["passive_data"], arrays["passive_indices"], arrays["passive_indptr"]),
        shape=(n, n),
    )
    if _sha256_csr(passive) != header["passive_sha256"]:
        raise ValueError("the stored passive dynamics do not match the header's digest")
    return passive, np.array(arrays["move_table"])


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
    map_only = header.get("map_only", [])
    if not isinstance(map_only, list) or not set(map_only) <= set(library._agents):
        raise TypeError("map_only does not match the library's members")
    library._map_only = set(map_only)
    full_members = [a for a in library._agents if a not in library._map_only]
    _check_visited(header, full_members, library.n_states)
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


def _check_visited(header: dict, members: list[str], n_states: int) -> None:
    """The first visits a file holds must be of full members and of states (any birth rule)."""
    visited = header.get("visited", {})
    if (
        not isinstance(visited, dict)
        or not set(visited) <= set(members)
        or any(
            not isinstance(states, list)
            or not all(type(x) is int and 0 <= x < n_states for x in states)
            for states in visited.values()
        )
    ):
        raise TypeError("visited does not match the library's members and states")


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
