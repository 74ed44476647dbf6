"""SharedTaskLibrary: the one online hierarchy that many foragers read and grow.

Data flow of one step (docs/algorithm.md, section 7)::

    view = library.view()                        # read-only snapshot for this step
    actions = {a: agents[a].act(obs[a], view)}
    ... env.step ...
    for a in sorted(agents): library.record(a, agents[a].observe(...))
    library.commit()                             # growth, refreshes; version += 1 on change

Records are applied in sorted forager order, so results never depend on dict order. "Independent
libraries" is the same class with one library per forager.

The parts, one module each:

- this module: members (:meth:`~SharedTaskLibrary.join`, roles), :meth:`~SharedTaskLibrary.record`,
  :meth:`~SharedTaskLibrary.commit` (the update schedule) and views;
- :mod:`shared_library.birth`: when a layer-0 subtask is born and how its factor column is seeded
  (``OnlineConfig.birth_scope``, given rooms);
- :mod:`shared_library.provenance`: who created and who used each subtask (analytics);
- :mod:`shared_library.store`: checkpoints (:meth:`~SharedTaskLibrary.save`,
  :meth:`~SharedTaskLibrary.load`);
- :mod:`mlmdp_marl.view`: the :class:`LibraryView` record foragers read.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable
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
    connected_support,
    copy_basis_target,
    grow_factors,
    local_rows,
    refine_factors,
    subtask_basis,
)
from mlmdp_marl.policies import column_normalised, row_normalised
from mlmdp_marl.readonly import read_only
from mlmdp_marl.view import LibraryView
from shared_library import partition, store
from shared_library.birth import BirthRule, make_birth_rule
from shared_library.provenance import Provenance
from shared_library.store import SCHEMA_VERSION

__all__ = ["Experience", "LibraryView", "SharedTaskLibrary", "SCHEMA_VERSION"]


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
        P = _checked_dynamics(passive_dynamics)
        n = P.shape[0]
        moves = _checked_moves(move_table, n)
        config = OnlineConfig() if config is None else config
        if not isinstance(config, OnlineConfig):
            raise TypeError(f"config must be an OnlineConfig; got {type(config).__name__}")
        rooms = None if subtask_rooms is None else _checked_rooms(subtask_rooms, n)
        neighbours, probs, actions = _neighbour_tables(P, moves)
        self._rooms: np.ndarray | None = rooms
        self._passive = P
        self._moves = moves.astype(np.int64)
        # per state, the states its actions reach: what a recorded transition may do
        self._reachable = tuple(frozenset(row) for row in self._moves.tolist())
        self.config = config
        self.n_states = n
        self._neighbours = neighbours
        self._neighbour_probs = probs
        self._neighbour_actions = actions
        self._agents: list[str] = []
        self._map_only: set[str] = set()  # members whose records teach the map only
        self.forager_configs: dict = {}  # member -> ForagerConfig, as saved (metadata only)
        self._factor_filters: tuple = ()  # diagnostics (add_factor_filter); never saved
        self._reset_state()
        for agent in agents:
            self.join(agent)

    def _reset_state(self) -> None:
        n_genesis = self.config.n_layers - 1  # layers that have subtasks
        # the map: states in discovery order; the first _n_modelled of them are in layer 0
        self._seen: list[int] = []
        self._is_seen = bytearray(self.n_states)  # a bytearray: the cheapest per-step lookup
        self._n_modelled = 0
        self._shared_counts = np.zeros(self.n_states)
        self._buffer: deque[int] | None = (
            deque(maxlen=self.config.buffer_size) if self.config.buffer_size else None
        )
        self._buffer_at_build: np.ndarray | None = None  # the buffer the layers were built on
        # births: the layer-0 rule, and the "library" count of the layers above
        self._birth: BirthRule = make_birth_rule(self.config, self.n_states, self._rooms)
        self._subtask_counts = [0] * n_genesis  # subtasks born at each layer
        self._higher_counter = [0] * max(0, n_genesis - 1)  # layer l >= 1: births towards k^l
        self._provenance = Provenance(self.n_states, n_genesis)
        # factors and their NMF memo: per layer with factors, (target digest, factor shape,
        # stalled) of its last refinement
        self._factors: list[FactorPair | None] = [None] * n_genesis
        self._nmf_memo: list[tuple[str, tuple[int, int], bool] | None] = [None] * n_genesis
        # subtask_partition: per layer with factors, the cell of each row at its last seeding
        # (named as D's columns), and the known graph / node ids of the last build
        self._partition: list[np.ndarray | None] = [None] * n_genesis
        self._partition_graph: list[tuple | None] = [None] * n_genesis
        self._partition_cells: list[tuple | None] = [None] * n_genesis  # (graph and k, cells)
        # the schedule (see commit)
        self._pending: dict[str, list[Experience]] = {}
        self._step = 0
        self._last_rebuild = -(10**9)
        self._last_nmf = 0
        self._nmf_wait = self.config.nmf_interval
        self._last_higher = 0
        # the built model and its view
        self.version = 0
        self._view: LibraryView | None = None
        self._layers: tuple[LayerModel, ...] = ()
        self._local0: np.ndarray | None = None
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
        if map_only and not self._birth.first_visits and agent not in self._agents:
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

    # ----------------------------------------------------------------- provenance
    def subtask_creators(self, layer: int = 0) -> tuple[str, ...]:
        """The forager whose experience triggered each subtask's genesis, in birth order."""
        return self._provenance.subtask_creators(layer)

    def main_subtasks(self) -> np.ndarray:
        """Per state, the layer-0 subtask of its largest membership (D) entry, shape
        (n_states,), int64; -1 where no subtask holds it (or the state is not modelled)."""
        return self._provenance.main_subtasks()

    def subtask_users(self) -> tuple[frozenset[str], ...]:
        """For each layer-0 subtask, the foragers that have been inside its region."""
        return self._provenance.subtask_users()

    @property
    def _users(self) -> list[set[str]]:
        """The users of each layer-0 subtask, live (:attr:`Provenance.users`; for tests)."""
        return self._provenance.users

    # ----------------------------------------------------------------- writes
    def record(self, agent: str, experience: Experience | None) -> None:
        """Queue one forager's experience for the next :meth:`commit` (changes nothing yet).

        Raises:
            ValueError: an unknown forager, a state that is not an index, a reward that is not
                finite, or a transition no action makes (``state_next`` not in the move table's
                row of ``state``).
            TypeError: ``experience`` not an Experience (None is ignored).
        """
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
                and _isfinite(reward)
                and state_next in self._reachable[state]  # a move's target: a state in [0, n)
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
        state, state_next = int(experience.state), int(experience.state_next)
        if state_next not in self._reachable[state]:
            raise ValueError(
                f"experience.state_next must be a state an action reaches from state {state} "
                f"(one of {sorted(self._reachable[state])}); got {state_next} from {agent!r}"
            )
        # queued as plain ints and a float, as the fast path's records are (commit unpacks them)
        record = Experience(
            int(experience.state), int(experience.state_next), float(experience.reward)
        )
        self._pending.setdefault(agent, []).append(record)

    def commit(self) -> int:
        """Apply the queued records in sorted forager order, then run at most one model
        update; return the version (one more than before if the update changed the model:
        the view's layers and factors, which foragers recompose on; the map alone growing
        does not change it).

        The updates, checked in this order; the first one due runs:

        ================ ============================================= =========================
        update           runs when                                     does
        ================ ============================================= =========================
        _rebuild         seen states wait to be modelled (waiting > 0  the base layer over every
                         and waiting >= refresh_growth * modelled)     seen state; factors grown
                         and refresh_interval steps have passed        to the subtasks born; the
                         since the last rebuild                        layers above rebuilt
        _grow_factors    first-visit births only ("visits"): the       factors grown to the
                         rebuild is due, no state waits and subtasks   subtasks born; the layers
                         were born (on modelled states) since the      above rebuilt; restarts
                         factors last grew                             the rebuild timer
        _refine          nmf_wait steps since the last refinement      KL-NMF updates of every
                         (doubles up to nmf_interval_max after each;   layer's factors; the
                         a birth resets it to nmf_interval)            layers above rebuilt if
                                                                       any changed
        _rebuild_higher  a buffer (buffer_size) and higher_interval    the layers above the base
                         steps since the last build of the layers      rebuilt on the current
                         above                                         buffer
        ================ ============================================= =========================

        With a single forager a first-visit birth always comes with a new state (which waits
        until the rebuild), so ``_grow_factors`` never runs and "visits" is "library".
        """
        self._apply_pending()
        self._step += 1
        update = self._due_update()
        if update is not None and update():
            self.version += 1
        return self.version

    def _due_update(self):
        """The update :meth:`commit` runs now (a bound method returning "changed"), or None."""
        cfg = self.config
        waiting = len(self._seen) - self._n_modelled
        due = self._step - self._last_rebuild >= cfg.refresh_interval
        if waiting > 0 and waiting >= cfg.refresh_growth * self._n_modelled and due:
            return self._rebuild
        if (
            self._birth.first_visits
            and due
            and waiting == 0
            and self._layers
            and self._unbuilt_subtasks()
        ):
            return self._grow_factors
        if self._layers and self._step - self._last_nmf >= self._nmf_wait:
            return self._refine
        if (
            self._buffer is not None
            and self._layers
            and self._step - self._last_higher >= cfg.higher_interval
        ):
            return self._rebuild_higher
        return None

    # ----------------------------------------------------------------- records
    def _apply_pending(self) -> None:
        """Apply and clear the queued records, in sorted forager order (the model is not
        changed: states new to the map wait for the next rebuild).

        Per record of a full member: its first visits (first-visit rules), then the states new
        to the library join the map (discoveries under the other rules), then the visit of
        ``state_next`` is counted. A map-only member's records only teach the map.
        """
        pending, self._pending = self._pending, {}
        is_seen = self._is_seen
        visit = self._birth.visit if self._birth.first_visits else None
        for agent in sorted(pending):
            if agent in self._map_only:
                for experience in pending[agent]:
                    self._learn_map(experience, None)
                continue
            for experience in pending[agent]:
                state, state_next, _ = experience  # ints (record queues them so)
                if visit is not None:
                    for found in visit(agent, state, state_next):
                        self._discover(agent, found)
                if is_seen[state] and is_seen[state_next]:
                    self._count_visit(agent, state_next)  # nothing new to the library
                else:
                    self._apply(agent, experience)

    def _apply(self, agent: str, experience: Experience) -> None:
        """A full member's record with a state new to the library: the new states join the
        map (discoveries of ``agent`` unless the rule counts first visits), then the visit of
        ``state_next`` is counted."""
        self._learn_map(experience, None if self._birth.first_visits else agent)
        self._count_visit(agent, int(experience.state_next))

    def _learn_map(self, experience: Experience, finder: str | None) -> None:
        """The states of a record that are new to the library join the map; each is a
        discovery of ``finder`` (None: of nobody, as for a map-only member's record or under a
        first-visit rule)."""
        for state in (experience.state, experience.state_next):
            state = int(state)
            if not self._is_seen[state]:
                self._is_seen[state] = 1
                self._seen.append(state)
                if finder is not None:
                    self._discover(finder, state)

    def _count_visit(self, agent: str, target: int) -> None:
        """One visit of ``target`` by ``agent``: shared counts, the buffer, subtask users."""
        self._shared_counts[target] += 1.0
        if self._buffer is not None:
            self._buffer.append(target)
        self._provenance.visit(agent, target)

    # ----------------------------------------------------------------- births
    def _discover(self, agent: str, state: int) -> None:
        """``agent`` discovered ``state`` (the birth rule says whether a subtask is born; rules
        that are born from the map report their births at a build, :meth:`_born_at_build`)."""
        if self._subtask_counts and self._birth.discover(agent, state):
            self._born(0, agent)

    def _born_at_build(self, base: LayerModel) -> None:
        """The layer-0 subtasks that the birth rule makes at a build on ``base`` (community
        cells: one for each new community of the known map)."""
        if not self._subtask_counts:
            return
        members = [agent for agent in self._agents if agent not in self._map_only]
        for agent in self._birth.births_at_build(
            lambda: self._layer_graph(0, base, [base]), self._subtask_counts[0], members
        ):
            self._born(0, agent)

    def _born(self, layer: int, agent: str) -> None:
        """A subtask of ``layer`` was born from ``agent``'s experience; above layer 0 a subtask
        is born every k^l births of the layer below (the paper's genesis rule)."""
        self._subtask_counts[layer] += 1
        self._provenance.born(layer, agent)
        self._nmf_wait = self.config.nmf_interval
        above = layer + 1
        if above < len(self._subtask_counts):
            self._higher_counter[layer] += 1
            if self._higher_counter[layer] >= self.config.genesis_factors[above]:
                self._higher_counter[layer] = 0
                self._born(above, agent)

    def _unbuilt_subtasks(self) -> bool:
        """True if layer-0 subtasks were born since the factors were last grown."""
        factors = self._factors[0] if self._factors else None
        built = factors.n_subtasks if factors is not None else 0
        return bool(self._subtask_counts) and self._subtask_counts[0] > built

    def add_factor_filter(self, rule: Callable[[FactorPair, LayerModel], FactorPair]) -> None:
        """A diagnostic: ``rule(factors, model)`` rewrites the layer-0 factors after every
        growth, before the layers above are built (e.g. the room cut of docs/issue14.md,
        :func:`mlmdp_marl.experiments.ablations.room_support`, which reads the env's rooms).

        Rules apply in the order added. A library with a filter cannot be saved (a rule is
        code, not data), so :meth:`save` refuses it.

        Raises:
            TypeError: ``rule`` is not callable.
        """
        if not callable(rule):
            raise TypeError(f"rule must be callable (factors, model) -> factors; got {rule!r}")
        self._factor_filters = (*self._factor_filters, rule)

    # ----------------------------------------------------------------- updates
    def _rebuild(self) -> bool:
        """The base layer over every seen state, then the factors and the layers above."""
        self._n_modelled = len(self._seen)
        base = build_base_layer(self._passive, np.array(self._seen, dtype=np.int64), self.config)
        self._last_rebuild = self._step
        self._build_higher([base])
        return True

    def _grow_factors(self) -> bool:
        """The factors grown to the subtasks born on modelled states, the layers above rebuilt
        (shares the rebuild timer: at most one build per refresh interval)."""
        self._last_rebuild = self._step
        self._build_higher(list(self._layers[:1]))
        return True

    def _rebuild_higher(self) -> bool:
        """The layers above the base rebuilt (on the current higher-layer buffer)."""
        self._build_higher(list(self._layers[:1]))
        return True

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
            if layer == 0 and not self._birth.refined:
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
        if not restoring and layers:
            self._born_at_build(layers[0])
        for layer in range(cfg.n_layers - 1):
            if layer >= len(layers) or (restoring and len(layers) >= saved_layers):
                break
            model = layers[layer]
            if restoring:
                factors = self._factors[layer]
                n_sub = factors.n_subtasks
            else:
                n_sub = self._subtask_counts[layer]
                before = self._factors[layer] if layer < len(self._factors) else None
                factors = self._grown(layer, model, n_sub, layers)
                if layer == 0 and cfg.subtask_support in ("local", "local_connected"):
                    if before is not None and before.n_subtasks:
                        old_states, old_subtasks = before.subtask_factor.shape
                        factors = local_rows(factors, old_states, old_subtasks, model)
                if (
                    layer == 0
                    and cfg.subtask_support in ("connected", "local_connected")
                    and n_sub > 0
                ):
                    factors = connected_support(factors, model)
                if layer == 0 and n_sub > 0:
                    for rule in self._factor_filters:
                        factors = rule(factors, model)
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
        base_factors = self._factors[0] if self._factors else None
        self._provenance.set_main(self._layers[0], base_factors)
        if cfg.mixture_basis and base_factors is not None and base_factors.n_subtasks:
            self._subtask_basis = read_only(subtask_basis(self._layers[0], base_factors, cfg))

    def _grown(
        self, layer: int, model: LayerModel, n_subtasks: int, layers: list | None = None
    ) -> FactorPair:
        """Layer ``layer``'s factors grown to ``model`` and ``n_subtasks`` subtasks: by the
        birth rule at layer 0, on birth blocks of k^l consecutive rows above; with
        ``subtask_partition`` on the partition of the layer's known graph (:meth:`_partitioned`)."""
        if (
            self.config.subtask_partition != "none"
            and n_subtasks > 0
            and (layer > 0 or self._birth.refined)
        ):
            return self._partitioned(layer, model, n_subtasks, layers or list(self._layers))
        if layer == 0:
            return self._birth.grow(self._factors[0], model, n_subtasks)
        return grow_factors(
            self._factors[layer],
            model.n_interior,
            n_subtasks,
            birth_block=self.config.genesis_factors[layer],
            boost=self.config.birth_boost,
        )

    def _layer_graph(
        self, layer: int, model: LayerModel, layers: list
    ) -> tuple[sp.csr_array, np.ndarray]:
        """The known graph of ``layer``'s interior and the id of each node (the tie-break
        order): the known map and state ids at layer 0; above, the graph of adjacent
        subtasks of the layer below (by their main subtask, the argmax of D) and the smallest
        state id of each subtask's region. ``layers``: the models of the build (below
        ``layer``)."""
        if layer == 0:
            cached = self._partition_graph[0]
            if cached is not None and cached[0] == model.n_interior:
                return cached[1], cached[2]
            graph = partition.known_graph(self._passive, model.states)
            ids = np.asarray(model.states, dtype=np.int64)
            self._partition_graph[0] = (model.n_interior, graph, ids)
            return graph, ids
        below_graph, below_ids = self._layer_graph(layer - 1, layers[layer - 1], layers)
        D = self._factors[layer - 1].subtask_factor
        labels = np.argmax(D, axis=1) if D.shape[1] else np.full(D.shape[0], -1)
        k = model.n_interior
        graph = partition.quotient_graph(below_graph, labels, k)
        ids = np.full(k, np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(ids, labels, below_ids)
        empty = ids == np.iinfo(np.int64).max
        ids[empty] = self.n_states + np.flatnonzero(empty)  # regionless subtasks: last, by name
        return graph, ids

    def _partitioned(
        self, layer: int, model: LayerModel, n_subtasks: int, layers: list
    ) -> FactorPair:
        """``subtask_partition``: the factors of ``layer`` on the partition of its known graph
        into ``n_subtasks`` cells (:mod:`shared_library.partition`), cells named after the
        current columns they overlap most. Where the partition is unchanged on the rows the
        factors already have, those rows are kept and new rows start on their cell (scaled to
        the cell's mean); otherwise the factors are re-seeded on the cells and the next
        refinement runs every KL update."""
        graph, ids = self._layer_graph(layer, model, layers)
        old = self._factors[layer]
        key = (n_subtasks, ids.tobytes(), graph.indptr.tobytes(), graph.indices.tobytes())
        cached = self._partition_cells[layer]
        before = self._partition[layer]
        if cached is not None and cached[0] == key:  # the same graph and k: the same cells
            if (
                old is not None
                and before is not None
                and before.size == old.subtask_factor.shape[0]
            ):
                return old  # already seeded on them (and maybe refined since)
            labels = cached[1]
        else:
            rule = self.config.subtask_partition
            if rule == "communities" and layer == 0:
                labels = partition.community_partition(
                    graph,
                    n_subtasks,
                    ids,
                    self.config.partition_resolution,
                    labels=self._birth.labels,
                )
            elif rule == "medoids":
                labels = partition.medoid_partition(graph, n_subtasks, ids)
            else:
                labels = partition.voronoi_partition(graph, n_subtasks, ids)
            self._partition_cells[layer] = (key, labels)
        previous_D = old.subtask_factor if old is not None and old.n_subtasks else None
        labels = partition.match_labels(labels, previous_D, n_subtasks)
        self._partition[layer] = labels
        floor = self.config.partition_floor
        if (
            before is not None
            and old is not None
            and old.n_subtasks == n_subtasks
            and before.size == old.subtask_factor.shape[0]
            and before.size <= labels.size
            and np.array_equal(before, labels[: before.size])
        ):
            if before.size == labels.size:
                return old
            D, W = old.subtask_factor, old.mixing_factor
            n_old, n_new = D.shape[0], labels.size
            scale = np.zeros(n_subtasks)
            np.add.at(scale, before, D[np.arange(n_old), before])
            scale /= np.maximum(np.bincount(before, minlength=n_subtasks), 1)
            scale = np.where(scale > 0, scale, D.max(axis=0, initial=0.0))
            fresh = labels[n_old:]
            rows = np.tile(floor * scale, (n_new - n_old, 1))
            rows[np.arange(n_new - n_old), fresh] = scale[fresh]
            columns = np.tile(W.mean(axis=1, keepdims=True), (1, n_new - n_old))
            return FactorPair(np.vstack([D, rows]), np.hstack([W, columns]))
        self._nmf_memo[layer] = None
        self._nmf_wait = self.config.nmf_interval
        return partition.partition_factors(labels, n_subtasks, floor)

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
    def save(self, path: str | os.PathLike, *, forager_configs: dict | None = None) -> None:
        """Write the library atomically (temporary file in the same folder, fsync, rename).

        The file holds a magic tag, a SHA-256 of everything after it, a JSON header (schema
        version, config, counters) and an ``.npz`` payload with the learning state and the
        environment (passive dynamics, move table): :mod:`shared_library.store`. Pending
        records must be committed first. ``forager_configs`` (member -> its
        :class:`~mlmdp_marl.agents.ForagerConfig`) are recorded with it, so a checkpoint holds
        both configurations of a run; :meth:`load` gives them back as ``forager_configs``.

        Raises:
            ValueError: pending records, or ``forager_configs`` naming a non-member.
            TypeError: a ``forager_configs`` value that is not a ForagerConfig.
        """
        store.save(self, path, forager_configs=forager_configs)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        passive_dynamics: object = None,
        move_table: object = None,
        config: OnlineConfig | None = None,
        *,
        subtask_rooms: object = None,
    ) -> SharedTaskLibrary:
        """Read a library written by :meth:`save`.

        A file of the current schema holds its environment, so ``load(path)`` alone works;
        ``passive_dynamics`` and ``move_table``, if given, are checked against the stored ones.
        A schema-2 file (older) needs them: pass the dynamics and move table it was grown on.
        ``config``, if given, must equal the saved one. ``subtask_rooms``: the room labels the
        library was built with, if any (checked; they are not stored).

        Raises:
            ValueError: a truncated, corrupted or foreign file, an unsupported schema version,
                a schema-2 file without ``passive_dynamics`` and ``move_table``, another
                environment's dynamics or move table (the message names which), other
                ``subtask_rooms``, or a ``config`` that differs from the saved one. Nothing
                half-built is ever returned.
        """
        return store.load(
            cls, path, passive_dynamics, move_table, config, subtask_rooms=subtask_rooms
        )

    def __repr__(self) -> str:
        layers = [(m.n_interior, self.n_subtasks(i)) for i, m in enumerate(self._layers)]
        return f"SharedTaskLibrary(version={self.version}, seen={self.n_seen}, layers={layers})"


# ----------------------------------------------------------------------------- checks
def _checked_dynamics(passive_dynamics: object) -> sp.csr_array:
    """``passive_dynamics`` as a float64 CSR array with distribution rows."""
    if not isinstance(passive_dynamics, (sp.sparray, sp.spmatrix)):
        raise TypeError(
            f"passive_dynamics must be a scipy sparse matrix; got {type(passive_dynamics).__name__}"
        )
    P = sp.csr_array(passive_dynamics, dtype=np.float64)
    n = P.shape[0]
    if P.shape != (n, n):
        raise ValueError(f"passive_dynamics must be square; got {P.shape}")
    sums = np.asarray(P.sum(axis=1)).ravel()
    if np.any(np.abs(sums - 1) > 1e-9) or np.any(P.data < 0):
        raise ValueError("passive_dynamics rows must be distributions (non-negative, sum 1)")
    return P


def _checked_moves(move_table: object, n: int) -> np.ndarray:
    """``move_table`` as an integer array (n, n_actions) of states."""
    moves = np.asarray(move_table)
    if moves.ndim != 2 or moves.shape[0] != n or not np.issubdtype(moves.dtype, np.integer):
        raise ValueError(
            f"move_table must be an integer array of shape ({n}, n_actions); got "
            f"{moves.dtype} {moves.shape}"
        )
    if moves.min() < 0 or moves.max() >= n:
        raise ValueError(f"move_table entries must lie in [0, {n})")
    return moves


def _checked_rooms(subtask_rooms: object, n: int) -> np.ndarray:
    """``subtask_rooms`` as read-only int64 labels >= 0, shape (n,)."""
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
    return read_only(rooms.astype(np.int64))


def _neighbour_tables(P: sp.csr_array, moves: np.ndarray) -> tuple[tuple, tuple, tuple]:
    """Per state: its passive next states, their probabilities and an action reaching each.

    Raises:
        ValueError: a passive next state that no action reaches.
    """
    neighbours, probs, actions = [], [], []
    for s in range(P.shape[0]):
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
    return tuple(neighbours), tuple(probs), tuple(actions)
