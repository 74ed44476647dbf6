"""Shared helpers for the library, persistence, online and forager tests.

Everything here uses public interfaces only: the env factories, ``SharedTaskLibrary`` and its
view, the forager contract (``act`` / ``observe``) and the documented file layout of
``SharedTaskLibrary.save`` (magic tag, 8-byte little-endian header length, JSON header, ``.npz``
payload).
"""

from __future__ import annotations

import io
import json

import numpy as np
import scipy.sparse as sp

from envs import corridor_v0, rooms_foraging_v0
from mlmdp_marl.agents import split_settings
from mlmdp_marl.experience import Experience
from mlmdp_marl.online import OnlineConfig

__all__ = [
    "MAGIC",
    "MIXTURE",
    "MIXTURE_FORAGER",
    "SMALL_CONFIG",
    "COMMUNITIES_CONFIG",
    "assert_snapshots_equal",
    "env_tables",
    "feed",
    "read_library_file",
    "rooms_env",
    "corridor_env",
    "random_walk_stream",
    "run_loop",
    "snapshot",
    "snapshot_digest",
]

MAGIC = b"MLMDPLIB"

# A config that grows a three-layer hierarchy within a few dozen steps on a 39-state env: a
# layer-0 subtask every 3 discoveries, on Voronoi cells (the default's community cells would
# give the env's four rooms; COMMUNITIES_CONFIG below).
SMALL_CONFIG = OnlineConfig(
    genesis_factors=(3, 2), nmf_interval=20, nmf_interval_max=80, subtask_partition="voronoi"
)
# The same with the default subtask rule: one layer-0 subtask per community of the known map.
COMMUNITIES_CONFIG = OnlineConfig(genesis_factors=(3, 2), nmf_interval=20, nmf_interval_max=80)
# The same in the paper's mixture form (Eq. 2) with accumulated higher-layer rewards: the
# library's part and the foragers' part.
MIXTURE, MIXTURE_FORAGER = split_settings(
    {
        "genesis_factors": (3, 2),
        "nmf_interval": 20,
        "nmf_interval_max": 80,
        "subtask_partition": "voronoi",
        "hierarchy": "mixture",
        "higher_reward": "accumulated",
        "novelty_sharpness": 1.0,
        "state_reward": -0.1,
    }
)


def rooms_env(n_agents: int = 3, n_rooms: int = 4, room_size: int = 3, max_cycles: int = 100_000):
    """A small corridor of rooms (4 rooms of 3 x 3: 39 states)."""
    return rooms_foraging_v0.parallel_env(
        n_rooms=n_rooms, room_size=room_size, n_agents=n_agents, max_cycles=max_cycles
    )


def corridor_env(n_states: int = 200, n_agents: int = 1, max_cycles: int = 100_000):
    return corridor_v0.parallel_env(n_states=n_states, n_agents=n_agents, max_cycles=max_cycles)


def env_tables(env) -> tuple[sp.csr_array, np.ndarray, list[str]]:
    """(passive dynamics, move table, agents) of an env from :mod:`envs`."""
    base = env.unwrapped
    return base.passive_dynamics(), np.asarray(base.layout.move_table), list(base.possible_agents)


def random_walk_stream(
    passive: sp.csr_array, agents: list[str], start: int, steps: int, seed: int
) -> list[list[tuple[str, Experience]]]:
    """Per step, one passive-dynamics transition per agent (agents walk independently)."""
    rng = np.random.default_rng(seed)
    position = dict.fromkeys(agents, int(start))
    stream = []
    for _ in range(steps):
        step = []
        for agent in agents:
            s = position[agent]
            lo, hi = passive.indptr[s], passive.indptr[s + 1]
            nxt = int(rng.choice(passive.indices[lo:hi], p=passive.data[lo:hi]))
            step.append((agent, Experience(s, nxt, 0.0)))
            position[agent] = nxt
        stream.append(step)
    return stream


def feed(library, stream, *, view_every_step: bool = True, order=None) -> None:
    """Record every step of ``stream`` (optionally permuting the agents) and commit."""
    for step in stream:
        if view_every_step:
            library.view()
        records = step if order is None else order(step)
        for agent, experience in records:
            library.record(agent, experience)
        library.commit()


def _dense(matrix) -> np.ndarray:
    return matrix.toarray() if sp.issparse(matrix) else np.array(matrix)


def snapshot(library) -> dict:
    """Everything observable about a library, as plain copies (for bit-for-bit comparisons)."""
    view = library.view()
    out = {
        "version": view.version,
        "agents": tuple(library.agents),
        "n_seen": library.n_seen,
        "seen_states": np.array(library.seen_states),
        "shared_counts": np.array(view.shared_counts),
        "local_index": np.array(view.local_index),
        "n_subtasks": tuple(library.n_subtasks(l) for l in range(library.config.n_layers)),
        "creators": tuple(library.subtask_creators(l) for l in range(library.config.n_layers - 1)),
        "users": library.subtask_users(),
        "subtask_basis": None if view.subtask_basis is None else np.array(view.subtask_basis),
    }
    for index, model in enumerate(view.layers):
        out[f"layer{index}.states"] = np.array(model.states)
        out[f"layer{index}.dynamics"] = _dense(model.interior_dynamics)
        out[f"layer{index}.frontier_mass"] = np.array(model.frontier_mass)
        out[f"layer{index}.reward"] = np.array(model.exponentiated_reward)
        out[f"layer{index}.frontier_z"] = np.array(model.frontier_desirability)
        if model.copy_basis is not None:
            out[f"layer{index}.copy_basis"] = np.array(model.copy_basis)
    for index, factors in enumerate(view.factors):
        out[f"D{index}"] = np.array(factors.subtask_factor)
        out[f"W{index}"] = np.array(factors.mixing_factor)
        out[f"membership{index}"] = np.array(view.membership[index])
        out[f"access{index}"] = np.array(view.access[index])
    return out


def assert_snapshots_equal(a: dict, b: dict, where: str = "") -> None:
    assert a.keys() == b.keys(), f"{where}: keys differ: {sorted(a.keys() ^ b.keys())}"
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray), f"{where}: {key} type differs"
            assert x.shape == y.shape, f"{where}: {key} shape {x.shape} != {y.shape}"
            assert np.array_equal(x, y), (
                f"{where}: {key} differs (max abs {np.max(np.abs(x - y)):.3g})"
            )
        else:
            assert x == y, f"{where}: {key}: {x!r} != {y!r}"


def read_library_file(path) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, arrays) of a file written by ``SharedTaskLibrary.save``."""
    with open(path, "rb") as handle:
        blob = handle.read()
    assert blob.startswith(MAGIC)
    start = len(MAGIC) + 32 + 8  # magic | SHA-256 of the rest | header length | header | npz
    size = int.from_bytes(blob[start - 8 : start], "little")
    header = json.loads(blob[start : start + size])
    with np.load(io.BytesIO(blob[start + size :]), allow_pickle=False) as payload:
        arrays = {name: np.array(payload[name]) for name in payload.files}
    return header, arrays


def run_loop(env, foragers, libraries, observations, steps, *, reverse: bool = False):
    """The multi-forager loop of ``play_foragers`` without the reset, logging every step.

    ``libraries`` maps agent -> library (shared or not). With ``reverse`` the actions dict,
    the act calls and the record calls follow reversed agent order (commit must not care).

    Returns:
        (log, observations): log has one (actions, next observations, rewards) tuple per step,
        each in sorted agent order.
    """
    agents = sorted(foragers)
    order = list(reversed(agents)) if reverse else agents
    unique = []
    for agent in agents:
        if all(libraries[agent] is not other for other in unique):
            unique.append(libraries[agent])
    log = []
    for _ in range(steps):
        views = {a: libraries[a].view() for a in order}
        actions = {a: foragers[a].act(observations[a], views[a]) for a in order}
        nxt, rewards, _, _, _ = env.step(actions)
        for a in order:
            experience = foragers[a].observe(
                observations[a], actions[a], rewards[a], nxt[a], views[a]
            )
            libraries[a].record(a, experience)
        for library in unique:
            library.commit()
        log.append(
            (
                tuple(int(actions[a]) for a in agents),
                tuple(int(nxt[a]) for a in agents),
                tuple(float(rewards[a]) for a in agents),
            )
        )
        observations = nxt
    return log, observations


def snapshot_digest(values: dict) -> str:
    """A SHA-256 of a :func:`snapshot` (for comparing libraries across processes)."""
    import hashlib

    digest = hashlib.sha256()
    for key in sorted(values):
        value = values[key]
        digest.update(key.encode())
        if isinstance(value, np.ndarray):
            digest.update(str(value.shape).encode())
            digest.update(np.ascontiguousarray(value).tobytes())
        elif key == "users":
            digest.update(repr([sorted(u) for u in value]).encode())
        else:
            digest.update(repr(value).encode())
    return digest.hexdigest()
