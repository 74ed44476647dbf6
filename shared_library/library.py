"""SharedTaskLibrary: the one online hierarchy that many foragers read and grow.

Data flow of one step (ARCHITECTURE section 2)::

    view = library.view()                        # read-only snapshot for this step
    actions = {a: agents[a].act(obs[a], view)}
    ... env.step ...
    for a in sorted(agents): library.record(a, agents[a].observe(...))
    library.commit()                             # growth, refreshes; version += 1 on change

Records are applied in sorted forager order, so results never depend on dict order. "Independent
libraries" is the same class with one library per forager.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from collections import deque
from dataclasses import dataclass, field
from math import isfinite as _isfinite

import numpy as np
import scipy.sparse as sp

from mlmdp_marl.experience import Experience
from mlmdp_marl.online import (
    FactorPair,
    LayerModel,
    OnlineConfig,
    access_matrix,
    build_base_layer,
    build_higher_layer,
    copy_basis_target,
    grow_factors,
    refine_factors,
    subtask_basis,
)
from mlmdp_marl.policies import column_normalised, row_normalised
from mlmdp_marl.readonly import read_only

__all__ = ["Experience", "LibraryView", "SharedTaskLibrary", "SCHEMA_VERSION"]

SCHEMA_VERSION = 2  # 2: the NMF memo (target digest, factor shape, stalled) per layer
_MAGIC = b"MLMDPLIB"
# File: magic (8 bytes) | SHA-256 of the rest (32) | header length (8) | JSON header | npz payload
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


@dataclass(frozen=True, eq=False)
class LibraryView:
    """A read-only snapshot of the library, consistent for one step (the agent-facing interface).

    Attributes:
        version: increases whenever the model changes.
        config: the OnlineConfig the library grows with.
        layers: the layer models, base first.
        factors: NMF factors of each layer that has subtasks (layer l's D has one row per layer-l
            interior state and one column per layer-l subtask).
        membership: row-normalised D per layer (soft subtask membership of each state).
        occupancy: column-normalised D per layer (soft occupancy of each subtask).
        access: raw access ``alpha D / max D`` per layer (E19), row form.
        subtask_basis: Z_T of layer 0 (n_0, n_subtasks), for the mixture form; None otherwise.
        local_index: global base state -> row of layer 0, -1 where not modelled.
        neighbours, neighbour_probs, neighbour_actions: per base state, the passive support, its
            probabilities and an action reaching each next state.
        shared_counts: visits summed over foragers (read-only), for count scope "shared".
    """

    version: int
    config: OnlineConfig
    layers: tuple[LayerModel, ...]
    factors: tuple[FactorPair, ...]
    membership: tuple[np.ndarray, ...]
    occupancy: tuple[np.ndarray, ...]
    access: tuple[np.ndarray, ...]
    subtask_basis: np.ndarray | None
    local_index: np.ndarray
    neighbours: tuple[np.ndarray, ...]
    neighbour_probs: tuple[np.ndarray, ...]
    neighbour_actions: tuple[np.ndarray, ...]
    shared_counts: np.ndarray
    n_states: int = field(default=0)
    base_stamp: tuple = ()  # (step of the last rebuild of layer 0, states it modelled)

    @property
    def n_layers(self) -> int:
        return len(self.layers)

    def n_subtasks(self, layer: int) -> int:
        return self.factors[layer].n_subtasks if layer < len(self.factors) else 0


class SharedTaskLibrary:
    """The online hierarchy shared by foragers: seen states, subtasks, factors and layers.

    Args:
        passive_dynamics: CSR array (n_states, n_states) of the environment (rows = from-state).
            Only rows of states some forager has seen enter the model (the map is learned online).
        move_table: int array (n_states, n_actions), the next state of each action.
        config: OnlineConfig.
        agents: the forager ids allowed to record (more may join later via :meth:`join`).
        subtask_rooms: optional int array (n_states,) of room labels (>= 0). Given, the layer-0
            subtasks are the rooms (one is born when a forager first sees a state of its room;
            D is the room membership, never refined by NMF) instead of NMF factors born every
            k^0 states: the "NMF versus given rooms" ablation. Layers above are as usual.

    Raises:
        TypeError, ValueError: on malformed dynamics, tables or agent ids.
    """

    def __init__(
        self,
        passive_dynamics: object,
        move_table: object,
        config: OnlineConfig | None = None,
        *,
        agents: list[str] | tuple[str, ...] = (),
        subtask_rooms: object = None,
    ) -> None:
        if not isinstance(passive_dynamics, (sp.sparray, sp.spmatrix)):
            raise TypeError(
                f"passive_dynamics must be a scipy sparse matrix; got "
                f"{type(passive_dynamics).__name__}"
            )
        P = sp.csr_array(passive_dynamics, dtype=np.float64)
        n = P.shape[0]
        if P.shape != (n, n):
            raise ValueError(f"passive_dynamics must be square; got {P.shape}")
        sums = np.asarray(P.sum(axis=1)).ravel()
        if np.any(np.abs(sums - 1) > 1e-9) or np.any(P.data < 0):
            raise ValueError("passive_dynamics rows must be distributions (non-negative, sum 1)")
        moves = np.asarray(move_table)
        if moves.ndim != 2 or moves.shape[0] != n or not np.issubdtype(moves.dtype, np.integer):
            raise ValueError(
                f"move_table must be an integer array of shape ({n}, n_actions); got "
                f"{moves.dtype} {moves.shape}"
            )
        if moves.min() < 0 or moves.max() >= n:
            raise ValueError(f"move_table entries must lie in [0, {n})")
        config = OnlineConfig() if config is None else config
        if not isinstance(config, OnlineConfig):
            raise TypeError(f"config must be an OnlineConfig; got {type(config).__name__}")
        if subtask_rooms is not None:
            rooms = np.asarray(subtask_rooms)
            if (
                rooms.shape != (n,)
                or not np.issubdtype(rooms.dtype, np.integer)
                or (rooms.size and rooms.min() < 0)
            ):
                raise ValueError(
                    f"subtask_rooms must be non-negative integer room labels of shape ({n},); "
                    f"got {rooms.dtype} {rooms.shape}"
                )
            subtask_rooms = read_only(rooms.astype(np.int64))
        self._rooms: np.ndarray | None = subtask_rooms
        self._passive = P
        self._moves = moves.astype(np.int64)
        self.config = config
        self.n_states = n
        neighbours, probs, actions = [], [], []
        for s in range(n):
            a, b = P.indptr[s], P.indptr[s + 1]
            targets = P.indices[a:b]
            neighbours.append(read_only(targets.astype(np.int64)))
            probs.append(read_only(P.data[a:b].copy()))
            act = np.array(
                [
                    int(np.flatnonzero(moves[s] == t)[0]) if np.any(moves[s] == t) else -1
                    for t in targets
                ]
            )
            if np.any(act < 0):
                raise ValueError(f"state {s}: a passive next state is reached by no action")
            actions.append(read_only(act))
        self._neighbours = tuple(neighbours)
        self._neighbour_probs = tuple(probs)
        self._neighbour_actions = tuple(actions)
        self._agents: list[str] = []
        self._map_only: set[str] = set()  # members whose records teach the map only
        for agent in agents:
            self.join(agent)
        self._reset_state()

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_env(cls, env: object, config: OnlineConfig | None = None) -> SharedTaskLibrary:
        """A library for a PettingZoo environment of :mod:`envs` (its layout and agents)."""
        base = getattr(env, "unwrapped", env)
        layout = base.layout
        return cls(
            base.passive_dynamics(), layout.move_table, config, agents=list(base.possible_agents)
        )

    def _reset_state(self) -> None:
        n_layers = self.config.n_layers
        self._seen: list[int] = []
        self._is_seen = bytearray(self.n_states)  # a bytearray: the cheapest per-step lookup
        self._n_modelled = 0
        self._shared_counts = np.zeros(self.n_states)
        self._subtask_counts = [0] * (n_layers - 1)  # subtasks born at each layer
        self._genesis_counter = [0] * (n_layers - 1)
        self._creators: list[list[str]] = [[] for _ in range(n_layers - 1)]
        # birth_scope "forager": each forager's layer-0 discoveries since its last subtask
        # ("creator": its last k^0 discoveries), and each layer-0 subtask's birth block
        self._forager_new: dict[str, list[int]] = {}
        self._birth_states: list[list[int]] = []
        self._block_found: list[tuple[int, str]] = []  # "creator_block": (state, forager)
        self._visited: dict[str, bytearray] = {}  # "visits": the states each forager has visited
        self._users: list[set[str]] = []  # per layer-0 subtask
        self._room_order: list[int] = []  # given rooms (subtask_rooms): labels in birth order
        self._room_born: set[int] = set()  # the same labels, for the per-state lookup
        self._factors: list[FactorPair | None] = [None] * (n_layers - 1)
        # per layer with factors: (target digest, factor shape, stalled) of its last refinement
        self._nmf_memo: list[tuple[str, tuple[int, int], bool] | None] = [None] * (n_layers - 1)
        # per global state, the layer-0 subtask of its largest D entry (-1: none or unmodelled)
        self._main_subtask: list[int] | None = None
        self._buffer: deque[int] | None = (
            deque(maxlen=self.config.buffer_size) if self.config.buffer_size else None
        )
        self._pending: dict[str, list[Experience]] = {}
        self._step = 0
        self._last_rebuild = -(10**9)
        self._last_nmf = 0
        self._nmf_wait = self.config.nmf_interval
        self._last_higher = 0
        self.version = 0
        self._view: LibraryView | None = None
        self._layers: tuple[LayerModel, ...] = ()
        self._local0: np.ndarray | None = None
        self._buffer_at_build: np.ndarray | None = None
        self._subtask_basis = None

    def join(self, agent: str, *, map_only: bool = False) -> None:
        """Let a new forager record into this library (at any time).

        ``map_only``: its records teach the library the map (the states they reach are
        modelled) and nothing else: no subtask genesis, no visit counts, no subtask users, not
        in the higher-layer buffer. With ``birth_scope="visits"`` the library's own foragers
        then grow their own hierarchy on a map that the map-only members help to learn.

        Raises:
            TypeError: ``agent`` not a non-empty string.
            ValueError: ``map_only`` not a bool, or ``agent`` already a member in the other
                role (the library is unchanged).
        """
        if not isinstance(agent, str) or not agent:
            raise TypeError(f"agent must be a non-empty string; got {agent!r}")
        if not isinstance(map_only, bool):
            raise ValueError(f"map_only must be a bool; got {map_only!r}")
        if map_only and self.config.birth_scope != "visits" and agent not in self._agents:
            raise ValueError(
                "a map-only member needs birth_scope='visits' (under the other scopes only "
                "states new to the library make subtasks, so the states it teaches never "
                f"would); the library has birth_scope={self.config.birth_scope!r}"
            )
        if agent in self._agents:
            if (agent in self._map_only) != map_only:
                role = "map-only" if agent in self._map_only else "full"
                raise ValueError(f"{agent!r} is already a {role} member of this library")
            return
        self._agents.append(agent)
        self._agents.sort()
        if map_only:
            self._map_only.add(agent)

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(self._agents)

    @property
    def map_members(self) -> tuple[str, ...]:
        """The members whose records teach the map only (:meth:`join` with ``map_only``)."""
        return tuple(sorted(self._map_only))

    # ----------------------------------------------------------------- reads
    def view(self) -> LibraryView:
        """The current read-only snapshot (rebuilt only when the model changes)."""
        if self._view is None or self._view.version != self.version:
            self._view = self._make_view()
        return self._view

    def _make_view(self) -> LibraryView:
        local = self._local0 if self._local0 is not None else np.full(self.n_states, -1)
        factors = tuple(f for f in self._factors[: max(0, len(self._layers))] if f is not None)
        factors = factors[: len(self._layers)]
        membership = tuple(read_only(row_normalised(f.subtask_factor)) for f in factors)
        occupancy = tuple(read_only(column_normalised(f.subtask_factor)) for f in factors)
        access = tuple(read_only(access_matrix(f, self.config)) for f in factors)
        counts = self._shared_counts.view()
        counts.flags.writeable = False
        return LibraryView(
            self.version,
            self.config,
            self._layers,
            factors,
            membership,
            occupancy,
            access,
            self._subtask_basis,
            read_only(local),
            self._neighbours,
            self._neighbour_probs,
            self._neighbour_actions,
            counts,
            self.n_states,
        )

    @property
    def n_seen(self) -> int:
        return len(self._seen)

    @property
    def seen_states(self) -> np.ndarray:
        return read_only(np.array(self._seen, dtype=np.int64))

    def n_subtasks(self, layer: int = 0) -> int:
        """Subtasks born at ``layer`` so far."""
        return self._subtask_counts[layer] if layer < len(self._subtask_counts) else 0

    def subtask_creators(self, layer: int = 0) -> tuple[str, ...]:
        """The forager whose experience triggered each subtask's genesis, in birth order."""
        return tuple(self._creators[layer])

    def main_subtasks(self) -> np.ndarray:
        """Per state, the layer-0 subtask of its largest membership (D) entry, shape
        (n_states,), int64; -1 where no subtask holds it (or the state is not modelled)."""
        if self._main_subtask is None:
            return read_only(np.full(self.n_states, -1, dtype=np.int64))
        return read_only(np.array(self._main_subtask, dtype=np.int64))

    def subtask_users(self) -> tuple[frozenset[str], ...]:
        """For each layer-0 subtask, the foragers that have been inside its region."""
        return tuple(frozenset(u) for u in self._users)

    # ----------------------------------------------------------------- writes
    def record(self, agent: str, experience: Experience | None) -> None:
        """Queue one forager's experience for the next :meth:`commit` (changes nothing yet)."""
        if agent not in self._agents:
            raise ValueError(f"unknown forager {agent!r}; known: {list(self._agents)}")
        if experience is None:
            return
        if type(experience) is Experience:  # the common case, checked in a few exact tests
            state, state_next, reward = experience
            n = self.n_states
            if (
                type(state) is int
                and type(state_next) is int
                and type(reward) is float
                and 0 <= state < n
                and 0 <= state_next < n
                and _isfinite(reward)
            ):
                queue = self._pending.get(agent)
                if queue is None:
                    self._pending[agent] = [experience]
                else:
                    queue.append(experience)
                return
        if not isinstance(experience, Experience):
            raise TypeError(f"experience must be an Experience; got {type(experience).__name__}")
        for name in ("state", "state_next"):
            value = getattr(experience, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, np.integer))
                or not (0 <= int(value) < self.n_states)
            ):
                raise ValueError(
                    f"experience.{name} must be a state index in [0, {self.n_states}); got "
                    f"{value!r} from {agent!r}"
                )
        if not np.isfinite(experience.reward):
            raise ValueError(f"experience.reward must be finite; got {experience.reward!r}")
        # queued as plain ints and a float, as the fast path's records are (commit unpacks them)
        record = Experience(
            int(experience.state), int(experience.state_next), float(experience.reward)
        )
        self._pending.setdefault(agent, []).append(record)

    def commit(self) -> int:
        """Apply queued records in sorted forager order, grow and refresh; return the version."""
        pending, self._pending = self._pending, {}
        changed = False
        is_seen = self._is_seen
        visits = self.config.birth_scope == "visits"
        for agent in sorted(pending):
            if agent in self._map_only:
                for experience in pending[agent]:
                    changed |= self._learn_map(experience)
                continue
            for experience in pending[agent]:
                if visits:
                    self._first_visits(agent, experience)
                state, state_next, _ = experience  # ints (record queues them so)
                if is_seen[state] and is_seen[state_next]:
                    self._count_visit(agent, state_next)  # nothing new: no genesis
                else:
                    changed |= self._apply(agent, experience)  # a state seen for the first time
        self._step += 1
        cfg = self.config
        waiting = len(self._seen) - self._n_modelled
        due = self._step - self._last_rebuild >= cfg.refresh_interval
        if waiting > 0 and waiting >= cfg.refresh_growth * self._n_modelled and due:
            self._rebuild()
            changed = True
        elif visits and due and waiting == 0 and self._layers and self._unbuilt_subtasks():
            # "visits": subtasks born on states the model already has (every seen state is
            # modelled: waiting == 0), so the factors grow without a base rebuild. With one
            # forager a birth always comes with a new state (waiting > 0 until the rebuild), so
            # this never runs and the run is the "library" rule's. It shares the rebuild timer:
            # at most one build per refresh interval.
            self._last_rebuild = self._step
            self._build_higher(list(self._layers[:1]))
            changed = True
        elif self._layers and self._step - self._last_nmf >= self._nmf_wait:
            changed |= self._refine()
        elif (
            self._buffer is not None
            and self._layers
            and (self._step - self._last_higher >= cfg.higher_interval)
        ):
            self._build_higher(list(self._layers[:1]))
            changed = True
        if changed:
            self.version += 1
        return self.version

    def _apply(self, agent: str, experience: Experience) -> bool:
        # "visits": genesis comes from _first_visits, not from the library's discoveries
        genesis = agent if self.config.birth_scope != "visits" else None
        changed = self._learn_map(experience, genesis)
        self._count_visit(agent, int(experience.state_next))
        return changed

    def _unbuilt_subtasks(self) -> bool:
        """True if layer-0 subtasks were born since the factors were last grown."""
        factors = self._factors[0] if self._factors else None
        built = factors.n_subtasks if factors is not None else 0
        return bool(self._subtask_counts) and self._subtask_counts[0] > built

    def _learn_map(self, experience: Experience, genesis: str | None = None) -> bool:
        """The states of a record that are new to the library join the map (True if any);
        each counts towards the genesis of ``genesis``'s subtasks (None: no genesis, as for
        a map-only member's record)."""
        changed = False
        for state in (experience.state, experience.state_next):
            state = int(state)
            if not self._is_seen[state]:
                self._is_seen[state] = 1
                self._seen.append(state)
                if genesis is not None:
                    self._count_new(0, genesis, state)
                changed = True
        return changed

    def _first_visits(self, agent: str, experience: Experience) -> None:
        """birth_scope "visits": every state ``agent`` visits for the first time counts
        towards its next subtask (F.2 per forager), known to the library or not."""
        visited = self._visited.get(agent)
        if visited is None:
            visited = self._visited[agent] = bytearray(self.n_states)
        for state in (experience.state, experience.state_next):
            state = int(state)
            if not visited[state]:
                visited[state] = 1
                self._count_new(0, agent, state)

    def _count_visit(self, agent: str, target: int) -> None:
        """One visit of ``target`` by ``agent``: shared counts, the buffer, subtask users."""
        self._shared_counts[target] += 1.0
        if self._buffer is not None:
            self._buffer.append(target)
        main = self._main_subtask
        if main is not None:
            subtask = main[target]
            if subtask >= 0:
                self._users[subtask].add(agent)

    def _count_new(self, layer: int, agent: str, state: int | None = None) -> None:
        """A state was added to ``layer``: subtask genesis every k^l new states (F.2).

        With ``subtask_rooms``, a layer-0 subtask is born instead when a state of a room not
        seen before is seen (the NMF-versus-given-rooms ablation).
        """
        if layer >= len(self._genesis_counter):
            return
        if layer == 0 and self._rooms is not None:
            label = int(self._rooms[state])
            if label in self._room_born:
                return
            self._room_born.add(label)
            self._room_order.append(label)
            born = True
        elif layer == 0 and self.config.birth_scope in ("forager", "visits"):
            found = self._forager_new.setdefault(agent, [])
            found.append(int(state))
            born = len(found) >= self.config.genesis_factors[0]
            if born:
                self._birth_states.append(found)
                self._forager_new[agent] = []
        elif layer == 0 and self.config.birth_scope == "creator_block":
            self._block_found.append((int(state), agent))
            self._genesis_counter[0] += 1
            born = self._genesis_counter[0] >= self.config.genesis_factors[0]
            if born:
                self._birth_states.append([s for s, a in self._block_found if a == agent])
                self._block_found = []
        elif layer == 0 and self.config.birth_scope == "creator":
            recent = self._forager_new.setdefault(agent, [])
            recent.append(int(state))
            del recent[: -self.config.genesis_factors[0]]
            self._genesis_counter[0] += 1
            born = self._genesis_counter[0] >= self.config.genesis_factors[0]
            if born:
                self._birth_states.append(list(recent))
        else:
            self._genesis_counter[layer] += 1
            born = self._genesis_counter[layer] >= self.config.genesis_factors[layer]
        if born:
            self._genesis_counter[layer] = 0
            self._subtask_counts[layer] += 1
            self._creators[layer].append(agent)
            self._nmf_wait = self.config.nmf_interval
            if layer == 0:
                self._users.append({agent})
            self._count_new(layer + 1, agent)

    def _rebuild(self) -> None:
        self._n_modelled = len(self._seen)
        base = build_base_layer(self._passive, np.array(self._seen, dtype=np.int64), self.config)
        self._last_rebuild = self._step
        self._build_higher([base])

    def _room_factors(self, model: LayerModel) -> FactorPair:
        """Layer-0 factors of given rooms: D = room membership of the modelled states, W = D^T."""
        column = np.full(int(self._rooms.max()) + 1, -1, dtype=np.int64)
        column[np.array(self._room_order, dtype=np.int64)] = np.arange(len(self._room_order))
        D = np.zeros((model.n_interior, len(self._room_order)))
        D[np.arange(model.n_interior), column[self._rooms[model.states]]] = 1.0
        return FactorPair(D, D.T.copy())

    def _refine(self) -> bool:
        """KL updates of every layer's factors on its sparse copy basis; True if any changed.

        After a change of the target or of the factor shape all ``nmf_iterations`` updates run.
        On unchanged data the updates stop once one gains less than ``nmf_tolerance``, and a
        layer whose last refinement ended so ("stalled") is skipped until its data change.
        """
        cfg = self.config
        layers = list(self._layers)
        refined = False
        for layer, model in enumerate(layers[:-1] if len(layers) > 1 else layers):
            factors = self._factors[layer] if layer < len(self._factors) else None
            if factors is None or not factors.n_subtasks:
                continue
            if layer == 0 and self._rooms is not None:
                continue  # given rooms are not refined
            target = copy_basis_target(model, cfg.nmf_threshold)
            shape = tuple(int(x) for x in factors.subtask_factor.shape)
            memo = self._nmf_memo[layer]
            unchanged = memo is not None and memo[0] == target.digest and memo[1] == shape
            if unchanged and memo[2]:
                continue
            history: list[float] = []
            self._factors[layer] = refine_factors(
                target,
                factors,
                cfg.nmf_iterations,
                tolerance=cfg.nmf_tolerance if unchanged else 0.0,
                history=history,
            )
            stalled = len(history) >= 2 and (
                history[-2] - history[-1] <= cfg.nmf_tolerance * abs(history[-1])
            )
            self._nmf_memo[layer] = (target.digest, shape, bool(stalled))
            refined = True
        self._last_nmf = self._step
        self._nmf_wait = min(2 * self._nmf_wait, cfg.nmf_interval_max)
        if refined:
            self._build_higher(layers[:1])
        return refined

    def _build_higher(self, layers: list[LayerModel], *, saved_layers: int | None = None) -> None:
        """Grow factors to the current sizes and (re)build every layer above the given ones.

        With ``saved_layers`` (on load) the stack is rebuilt exactly as the last build made it:
        the factors as saved (not grown), the buffer as it was then, ``saved_layers`` layers.
        """
        cfg = self.config
        restoring = saved_layers is not None
        for layer in range(cfg.n_layers - 1):
            if layer >= len(layers) or (restoring and len(layers) >= saved_layers):
                break
            model = layers[layer]
            if restoring:
                factors = self._factors[layer]
                n_sub = factors.n_subtasks
            else:
                n_sub = self._subtask_counts[layer]
                if layer == 0 and self._rooms is not None:
                    factors = self._room_factors(model)
                elif layer == 0 and cfg.birth_scope != "library":
                    local = np.full(self.n_states, -1, dtype=np.int64)
                    local[model.states] = np.arange(model.n_interior)
                    factors = grow_factors(
                        self._factors[layer],
                        model.n_interior,
                        n_sub,
                        boost=cfg.birth_boost,
                        birth_rows=[local[block] for block in self._birth_states],
                    )
                else:
                    factors = grow_factors(
                        self._factors[layer],
                        model.n_interior,
                        n_sub,
                        birth_block=cfg.genesis_factors[layer],
                        boost=cfg.birth_boost,
                    )
                self._factors[layer] = factors
                if n_sub < 1:
                    break
            buffer_states = None
            if layer == 0 and self._buffer is not None:
                if not restoring:
                    self._buffer_at_build = np.fromiter(self._buffer, dtype=np.int64)
                if self._buffer_at_build is not None:
                    buffer_states = self._buffer_local(model, self._buffer_at_build)
            layers.append(
                build_higher_layer(
                    model, factors, cfg, subtask_ids=np.arange(n_sub), buffer_states=buffer_states
                )
            )
        self._layers = tuple(layers)
        self._set_local_index()
        self._last_higher = self._step
        base_factors = self._factors[0]
        self._main_subtask = None
        if base_factors is not None and base_factors.n_subtasks:
            D = base_factors.subtask_factor
            local = np.argmax(D, axis=1)
            local[~(D.max(axis=1) > 0)] = -1
            main = np.full(self.n_states, -1, dtype=np.int64)
            main[self._layers[0].states] = local
            self._main_subtask = main.tolist()
        if cfg.hierarchy == "mixture" and base_factors is not None and base_factors.n_subtasks:
            self._subtask_basis = read_only(subtask_basis(self._layers[0], base_factors, cfg))

    def _buffer_local(self, model: LayerModel, buffer: np.ndarray) -> np.ndarray:
        local = np.full(self.n_states, -1, dtype=np.int64)
        local[model.states] = np.arange(model.n_interior)
        idx = local[buffer]
        return idx[idx >= 0]

    def _set_local_index(self) -> None:
        local = np.full(self.n_states, -1, dtype=np.int64)
        if self._layers:
            local[self._layers[0].states] = np.arange(self._layers[0].n_interior)
        self._local0 = read_only(local)

    # ----------------------------------------------------------------- persistence
    def _state_arrays(self) -> dict[str, np.ndarray]:
        arrays = {
            "seen": np.array(self._seen, dtype=np.int64),
            "shared_counts": self._shared_counts,
            "buffer": np.fromiter(self._buffer or (), dtype=np.int64),
            "buffer_at_build": (
                self._buffer_at_build
                if self._buffer_at_build is not None
                else np.zeros(0, dtype=np.int64)
            ),
        }
        for layer, factors in enumerate(self._factors):
            if factors is not None:
                arrays[f"D{layer}"] = factors.subtask_factor
                arrays[f"W{layer}"] = factors.mixing_factor
        return arrays

    def _header(self) -> dict:
        return {
            "schema_version": SCHEMA_VERSION,
            "config": self.config.to_dict(),
            "n_states": self.n_states,
            "passive_sha256": _sha256_csr(self._passive),
            "agents": list(self._agents),
            "n_modelled": self._n_modelled,
            "subtask_counts": list(self._subtask_counts),
            "genesis_counter": list(self._genesis_counter),
            "creators": self._creators,
            "users": [sorted(u) for u in self._users],
            "step": self._step,
            "last_rebuild": self._last_rebuild,
            "last_nmf": self._last_nmf,
            "nmf_wait": self._nmf_wait,
            "last_higher": self._last_higher,
            "version": self.version,
            "factor_layers": [i for i, f in enumerate(self._factors) if f is not None],
            "model_layers": len(self._layers),
            "has_buffer_at_build": self._buffer_at_build is not None,
            "subtask_rooms_sha256": _sha256_array(self._rooms),
            "room_order": list(self._room_order),
            "forager_new": {agent: list(found) for agent, found in self._forager_new.items()},
            "birth_states": [list(block) for block in self._birth_states],
            "block_found": [[state, agent] for state, agent in self._block_found],
            "map_only": sorted(self._map_only),
            "visited": {
                agent: np.flatnonzero(np.frombuffer(seen, dtype=np.uint8)).tolist()
                for agent, seen in self._visited.items()
            },
            "nmf_memo": [
                None if m is None else {"digest": m[0], "shape": list(m[1]), "stalled": m[2]}
                for m in self._nmf_memo
            ],
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write the library atomically (temporary file in the same folder, fsync, rename).

        The file holds a magic tag, a SHA-256 of everything after it, a JSON header (schema
        version, config, counters) and an ``.npz`` payload. Pending records must be committed
        first.
        """
        if self._pending:
            raise ValueError("commit() the pending records before save()")
        buffer = io.BytesIO()
        np.savez(buffer, **self._state_arrays())
        payload = buffer.getvalue()
        header_bytes = json.dumps(self._header(), sort_keys=True).encode()
        body = len(header_bytes).to_bytes(8, "little") + header_bytes + payload
        blob = _MAGIC + hashlib.sha256(body).digest() + body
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

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        passive_dynamics: object,
        move_table: object,
        config: OnlineConfig | None = None,
        *,
        subtask_rooms: object = None,
    ) -> SharedTaskLibrary:
        """Read a library written by :meth:`save` for the same environment.

        ``subtask_rooms``: the room labels the library was built with, if any (checked).

        Raises:
            ValueError: a truncated, corrupted or foreign file, another schema version, another
                environment's dynamics, or a ``config`` that differs from the saved one. Nothing
                half-built is ever returned.
        """
        with open(path, "rb") as handle:
            blob = handle.read()
        name = repr(os.fspath(path))
        digest_end = len(_MAGIC) + 32
        if len(blob) < digest_end + 8 or not blob.startswith(_MAGIC):
            raise ValueError(f"{name} is not a mlmdp-marl library file")
        body = blob[digest_end:]
        if hashlib.sha256(body).digest() != blob[len(_MAGIC) : digest_end]:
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
        if header.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(
                f"library schema version {header.get('schema_version')!r} is not supported "
                f"(expected {SCHEMA_VERSION})"
            )
        payload = body[8 + size :]
        try:
            saved_config = OnlineConfig.from_dict(header["config"])
        except (TypeError, ValueError) as error:
            raise ValueError(f"{name} holds an invalid config: {error}") from error
        if config is not None and config != saved_config:
            raise ValueError(
                f"config does not match the saved library: saved {saved_config}, given {config}"
            )
        library = cls(
            passive_dynamics,
            move_table,
            saved_config,
            agents=header["agents"],
            subtask_rooms=subtask_rooms,
        )
        if _sha256_csr(library._passive) != header["passive_sha256"]:
            raise ValueError("the saved library was grown on another environment's dynamics")
        if header.get("subtask_rooms_sha256") != _sha256_array(library._rooms):
            raise ValueError(
                "subtask_rooms do not match the saved library's (given rooms or their absence)"
            )
        try:
            arrays = np.load(io.BytesIO(payload), allow_pickle=False)
            library._restore(header, arrays)
        except (KeyError, TypeError, AttributeError, IndexError, OSError) as error:
            raise ValueError(f"{name} has a malformed library payload: {error!r}") from error
        return library

    def _restore(self, header: dict, arrays) -> None:
        seen = arrays["seen"]
        self._seen = [int(s) for s in seen]
        for state in self._seen:
            self._is_seen[state] = 1
        self._shared_counts = np.array(arrays["shared_counts"], dtype=np.float64)
        if self._buffer is not None:
            self._buffer.extend(int(s) for s in arrays["buffer"])
            if header.get("has_buffer_at_build"):
                self._buffer_at_build = np.array(arrays["buffer_at_build"], dtype=np.int64)
        self._subtask_counts = list(header["subtask_counts"])
        self._genesis_counter = list(header["genesis_counter"])
        self._creators = [list(c) for c in header["creators"]]
        self._users = [set(u) for u in header["users"]]
        self._room_order = [int(label) for label in header.get("room_order", [])]
        self._room_born = set(self._room_order)
        self._forager_new = {
            str(agent): [int(x) for x in found]
            for agent, found in header.get("forager_new", {}).items()
        }
        self._birth_states = [[int(x) for x in block] for block in header.get("birth_states", [])]
        self._block_found = [(int(x), str(a)) for x, a in header.get("block_found", [])]
        map_only = header.get("map_only", [])
        visited = header.get("visited", {})
        if (
            not isinstance(map_only, list)
            or not set(map_only) <= set(self._agents)
            or not isinstance(visited, dict)
            or not set(visited) <= set(self._agents) - set(map_only)
            or any(
                not isinstance(states, list)
                or not all(type(x) is int and 0 <= x < self.n_states for x in states)
                for states in visited.values()
            )
        ):
            raise TypeError("map_only / visited do not match the library's members and states")
        self._map_only = set(map_only)
        self._visited = {}
        for agent, states in visited.items():
            seen = self._visited[agent] = bytearray(self.n_states)
            for state in states:
                seen[state] = 1
        for layer in header["factor_layers"]:
            self._factors[layer] = FactorPair(
                np.array(arrays[f"D{layer}"]), np.array(arrays[f"W{layer}"])
            )
        self._nmf_memo = _parse_nmf_memo(header["nmf_memo"], len(self._nmf_memo))
        self._step = header["step"]
        self._last_rebuild = header["last_rebuild"]
        self._last_nmf = header["last_nmf"]
        self._nmf_wait = header["nmf_wait"]
        self._n_modelled = header["n_modelled"]
        if self._n_modelled:
            base = build_base_layer(
                self._passive,
                np.array(self._seen[: self._n_modelled], dtype=np.int64),
                self.config,
            )
            self._build_higher([base], saved_layers=header["model_layers"])
        self._last_higher = header["last_higher"]
        self.version = header["version"]

    def __repr__(self) -> str:
        layers = [(m.n_interior, self.n_subtasks(i)) for i, m in enumerate(self._layers)]
        return f"SharedTaskLibrary(version={self.version}, seen={self.n_seen}, layers={layers})"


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
