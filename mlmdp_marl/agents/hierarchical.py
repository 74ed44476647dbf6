"""HierarchicalForager: the paper's online agent, a thin shell over the forager kernels.

The forager holds its own state (visit counts, generator, the copy weights of its composed
task and, in the mixture form, its current instruction) and its own :class:`ForagerConfig`;
the hierarchy is read from a library view (:class:`mlmdp_marl.view.LibraryView`) and grown
only by the library, from the experience ``observe`` returns. Every rule it applies is a
kernel of :mod:`mlmdp_marl.forager_kernels`, batched over foragers: :func:`recompose` takes
one forager or many.

Conditions:

=========  =========================================================================
passive    a = p (the reference random walk)
explore    count-based exploration only (E22): flat copy weights
hier       the hierarchy without base-layer novelty (novelty only at higher layers)
online     exploration and hierarchy together (the paper's agent)
=========  =========================================================================

Forms (``config.hierarchy``): ``"weights"`` composes the lower task by multiplying its copy
weights with the higher layer's desirability (docs/DECISIONS.md); ``"mixture"`` is the
paper's Eq. 2 with the hierarchical component driven by the instruction (E17) of an
activated subtask (:mod:`mlmdp_marl.agents.mixture`).

A recomposition (every ``recompose_interval`` own steps, and whenever the view changes) fixes
each copy's *offset*, ``log w_j = offset_j - beta f_j``; between recompositions a visit
changes one weight by that same formula (:func:`~mlmdp_marl.forager_kernels.copy_weight`).
z is computed only where the policy reads it: at the next states (and, when recomposing, at
the forager's own state), from rows of the copy basis solved on demand
(:mod:`mlmdp_marl.agents.tables`).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Sequence

import numpy as np

from mlmdp_marl.agents.base import as_generator, check_agent_id, check_state
from mlmdp_marl.agents.config import ForagerConfig
from mlmdp_marl.agents.mixture import mixture_choice
from mlmdp_marl.agents.tables import basis_rows, state_table
from mlmdp_marl.experience import Experience
from mlmdp_marl.forager_kernels import (
    LOG_TOP,
    base_tasks,
    copy_weight,
    copy_weights,
    count_units,
    draw_index,
    higher_layers,
    most_likely,
    near_max,
    next_state_index,
    range_scaled,
    target_desirability,
    task_weights,
)
from mlmdp_marl.online import layer_desirability

__all__ = ["CONDITIONS", "HierarchicalForager", "recompose", "recompose_due"]

CONDITIONS = ("passive", "explore", "hier", "online")
_INT64 = np.int64
_EMPTY = np.zeros(0)
_NO_ROWS = np.zeros((1, 1))
_NO_FACTOR = np.zeros((0, 0))
_UNBOUND = None.__class__  # no view seen yet (a sentinel no view can be)


def base_sharpness(condition: str, config: ForagerConfig) -> float:
    """beta of the base layer's copy weights: none for the "hier" condition."""
    return 0.0 if condition == "hier" else float(config.novelty_sharpness)


def composes_weights(condition: str, config: ForagerConfig) -> bool:
    """True if the higher layers multiply the base copy weights (the weights form)."""
    return config.hierarchy == "weights" and condition in ("hier", "online")


def _scale(shift: float) -> float:
    return math.exp(min(shift, LOG_TOP))


def kernel_inputs(view: object) -> tuple:
    """The view's arrays in the form the kernels take (contiguous, one writability), built
    once per view: (occupancies, memberships, higher copy bases, higher frontiers, M_0)."""
    cached = _INPUTS.get(view)
    if cached is None:
        n_higher = len(view.layers) - 1

        def own(array) -> np.ndarray:
            return np.array(array, dtype=np.float64, order="C")

        membership0 = own(view.membership[0]) if view.membership else np.zeros((0, 0))
        cached = (
            tuple(own(view.occupancy[layer]) for layer in range(n_higher)),
            tuple(own(view.membership[layer]) for layer in range(n_higher)),
            tuple(own(view.layers[layer].copy_basis) for layer in range(1, n_higher + 1)),
            tuple(
                own(view.layers[layer].frontier_desirability) for layer in range(1, n_higher + 1)
            ),
            membership0,
        )
        _INPUTS[view] = cached
    return cached


_INPUTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def higher_desirabilities(
    view: object, counts: np.ndarray, here: np.ndarray, config: ForagerConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The higher layers for K foragers (:func:`~mlmdp_marl.forager_kernels.higher_layers`).

    Args:
        counts: (K, n_0) visit counts of the base layer's states.
        here: (K,) local base states (-1: not modelled).

    Returns:
        (the base copy weights' log factor (K, n_0), u^1 (K, n_1), layer 1's scales (K,)).
    """
    occupancies, memberships, bases, frontiers, _ = kernel_inputs(view)
    return higher_layers(
        np.ascontiguousarray(counts),
        np.ascontiguousarray(here, dtype=np.int64),
        occupancies,
        memberships,
        bases,
        frontiers,
        float(config.higher_novelty_sharpness),
        float(config.instruction_sharpness),
    )


def _composes(view: object) -> bool:
    """True if ``view`` has a layer above the base with at least two subtasks to compose."""
    return len(view.layers) >= 2 and view.n_subtasks(0) >= 2


def recompose(
    view: object,
    foragers: Sequence[HierarchicalForager],
    states: Sequence[int],
    tables: Sequence[object] | None = None,
):
    """Recompose the tasks of foragers of one condition and config reading ``view``.

    Every forager's row is computed independently by the same kernels, so a forager's result
    does not depend on the batch it is in. Sets each forager's offsets, copy weights and
    frontier scale, and clears its instruction (mixture form).

    Args:
        view: the library view they all read.
        foragers: K foragers, all with one condition and one config.
        states: (K,) their current base states (global ids).
        tables: their states' :func:`~mlmdp_marl.agents.tables.state_table` at ``view``, when
            the caller has them (else looked up).

    Raises:
        ValueError: foragers of different conditions or configs; not one state (and, when
            given, one table) per forager.
    """
    first = foragers[0]
    for forager in foragers[1:]:
        if forager.condition != first.condition or forager.config != first.config:
            raise ValueError("recompose batches foragers of one condition and one config")
    if len(states) != len(foragers):
        raise ValueError(
            f"recompose needs one state per forager; got {len(states)} for {len(foragers)}"
        )
    if tables is not None and len(tables) != len(foragers):
        raise ValueError(
            f"recompose needs one state table per forager; got {len(tables)} for {len(foragers)}"
        )
    if not view.layers:
        for forager, state in zip(foragers, states, strict=True):
            _composed(forager, view, state)
            forager._offsets = forager._weights = _EMPTY
            forager._moves_weights = forager._far = False
            forager._full_z = None
            forager._scale = forager._count_unit = 1.0
        return
    if tables is None:
        tables = [state_table(view, state) for state in states]
    base = view.layers[0]
    if len(foragers) == 1:
        counts = first._count_source(view)[base.states][None]
        here = np.array([tables[0].here], dtype=np.int64)
        slots = np.array([max(tables[0].slot, 0)], dtype=np.int64)
    else:
        counts = np.stack([f._count_source(view) for f in foragers])[:, base.states]
        here = np.array([table.here for table in tables], dtype=np.int64)
        slots = np.array([max(table.slot, 0) for table in tables], dtype=np.int64)
    beta = base_sharpness(first.condition, first.config)
    factor = _NO_FACTOR
    holds: list = [None] * len(foragers)
    if composes_weights(first.condition, first.config) and _composes(view):
        factor, u_one, _ = higher_desirabilities(view, counts, here, first.config)
        if first.config.hold_instruction:
            factor, holds = _held_instructions(view, foragers, factor, u_one, here)
    units = np.ones(len(foragers))
    novelty_counts = counts  # the counts the base layer's novelty reads, in their units
    if first.config.novelty_form == "relative":
        units = count_units(counts)
        novelty_counts = counts / units[:, None]
    membership0 = kernel_inputs(view)[4]
    log_w, offsets, weights, scales, far = base_tasks(
        novelty_counts,
        factor,
        here,
        basis_rows(base).store,
        slots,
        base.frontier_desirability,
        membership0,
        beta,
    )
    if far.any():
        for k in np.flatnonzero(far):  # the desirable copies may be beyond the rows' range
            spot = int(here[k])
            log_w[k], scales[k] = range_scaled(
                log_w[k],
                _solved_z_here(base, spot, log_w[k]),
                near_max(membership0, log_w[k], spot),
            )
            row_offsets, row_weights = task_weights(
                log_w[k : k + 1], novelty_counts[k : k + 1], beta
            )
            offsets[k], weights[k] = row_offsets[0], row_weights[0]
    moves = first._beta > 0.0 and not first._shared  # a visit moves a weight (own counts)
    for k, forager in enumerate(foragers):  # nothing is changed before this line
        _composed(forager, view, states[k])
        forager._offsets = offsets[k]
        forager._weights = weights[k]
        forager._moves_weights = moves
        forager._scale = float(scales[k])
        forager._far = bool(far[k])  # z solved whole (when next read), not from rows
        forager._full_z = None
        forager._count_unit = float(units[k])
        forager._held = holds[k]


def _held_instructions(
    view: object,
    foragers: Sequence[HierarchicalForager],
    factor: np.ndarray,
    u_one: np.ndarray,
    here: np.ndarray,
) -> tuple[np.ndarray, list]:
    """``hold_instruction``: each forager's base factor (K, n_0), its held one while it is not
    yet in the layer-1 state that one points to and the view is the one it was made on, and
    the holds to keep: (view version, target layer-1 state, factor row) per forager."""
    occupancy = kernel_inputs(view)[0][0]  # O_0, (n_0, n_1)
    out = factor.copy()
    holds = []
    for k, forager in enumerate(foragers):
        position = most_likely(occupancy[here[k]]) if here[k] >= 0 else -1
        held = forager._held
        if held is not None and held[0] == view.version and position != held[1]:
            out[k] = held[2]
            holds.append(held)
        else:
            holds.append((view.version, int(np.argmax(u_one[k])), factor[k].copy()))
    return out, holds


def _composed(forager: HierarchicalForager, view: object, state: int) -> None:
    """A forager's bookkeeping of a fresh composition at ``view`` from ``state``."""
    forager._version = view.version
    forager._since_refresh = 0
    forager._here = int(state)
    forager._instruction = None
    forager._hl_desirability = None


def solved_desirability(base: object, weights: np.ndarray, scale: float) -> np.ndarray:
    """z = Z w + s z_frontier over the whole base layer, by its factorisation (E9), (n_0,)."""
    z = layer_desirability(base, weights)
    return z + (scale - 1.0) * base.frontier_desirability if scale != 1.0 else z


def _solved_z_here(base: object, here: int, log_w: np.ndarray) -> Callable[[float], float]:
    return lambda shift: float(
        solved_desirability(base, np.exp(log_w + shift), _scale(shift))[here]
    )


class HierarchicalForager:
    """An LMDP forager using the online hierarchy of a (shared) library.

    Args:
        agent_id: the forager's name (e.g. ``"forager_0"``).
        n_states: number of base states of the environment.
        condition: one of :data:`CONDITIONS`.
        config: its :class:`ForagerConfig` (default: the tuned defaults).
        rng: a ``np.random.Generator`` or an int seed.

    ``act(observation, view)`` returns an action in 0..4 (one draw from the generator);
    ``observe(...)`` counts the visit and returns an
    :class:`~mlmdp_marl.experience.Experience` for the library.
    """

    def __init__(
        self,
        agent_id: str,
        n_states: int,
        *,
        condition: str = "online",
        config: ForagerConfig | None = None,
        rng: object = None,
    ) -> None:
        self.agent_id = check_agent_id(agent_id)
        if (
            isinstance(n_states, bool)
            or not isinstance(n_states, (int, np.integer))
            or (n_states < 1)
        ):
            raise ValueError(f"n_states must be an integer >= 1; got {n_states!r}")
        if condition not in CONDITIONS:
            raise ValueError(f"condition must be one of {CONDITIONS}; got {condition!r}")
        config = ForagerConfig() if config is None else config
        if not isinstance(config, ForagerConfig):
            raise TypeError(f"config must be a ForagerConfig; got {type(config).__name__}")
        self.condition = condition
        self.config = config
        self.n_states = int(n_states)
        self.rng = as_generator(rng)
        self.counts = np.zeros(self.n_states)
        self.activations = 0
        self._beta = base_sharpness(condition, config)
        self._mixture = config.hierarchy == "mixture" and condition in ("hier", "online")
        self._shared = config.count_scope == "shared" and self._beta > 0.0
        self._passive = condition == "passive"
        self._interval = config.recompose_interval
        self._alpha = float(config.passive_weight)
        self._tables: dict | None = None
        self._basis: object = None
        self._optimism = 1.0
        self._counts_read = self.counts
        self._version = -1
        self._since_refresh = 0
        self._here = 0
        self._offsets = self._weights = _EMPTY
        self._moves_weights = False
        self._far = False
        self._scale = 1.0
        self._count_unit = 1.0  # the unit of the counts its novelty reads (novelty_form)
        self._instruction: np.ndarray | None = None
        self._hl_desirability: np.ndarray | None = None
        self._full_z: np.ndarray | None = None  # far: z = Z w + s z_f, None until solved
        self._held: tuple | None = None  # hold_instruction: (version, target, factor row)
        self._view: object = _UNBOUND

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_view"] = _UNBOUND  # a view holds factorisations, which do not pickle
        state["_tables"] = state["_basis"] = None
        return state

    # ------------------------------------------------------------------ contract
    def act(self, observation: object, view: object) -> int:
        """Draw a next state from the composite policy at ``observation``; return its action."""
        state = self._state(observation, "observation")
        if view is not self._view:
            self._bind(view)
        table = self._tables.get(state) if self._tables is not None else None
        if table is None:
            table = state_table(view, state)
        if self._passive:
            return table.actions[draw_index(table.probs, self.rng.random())]
        if view.version != self._version or self._since_refresh >= self._interval:
            recompose(view, [self], [state], [table])
        elif self._shared and self._weights.size:
            self._follow_shared_counts(view)
        if self._mixture:
            return table.actions[mixture_choice(self, view, table, self._targets_z(view, table))]
        index = next_state_index(
            table.probs, self._alpha, self.rng.random(), *self._at_targets(view, table)
        )
        return table.actions[index]

    def observe(
        self,
        observation: object,
        action: int,
        reward: float,
        observation_next: object,
        view: object = None,
    ) -> Experience:
        """Count the visit to ``observation_next`` and return the transition for the library."""
        state = self._state(observation, "observation")
        state_next = self._state(observation_next, "observation_next")
        if type(reward) is not float or not math.isfinite(reward):
            reward = _checked_reward(reward, self.agent_id)
        if type(action) is not int and (
            isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer))
        ):
            raise TypeError(
                f"action must be an int; got {type(action).__name__} for {self.agent_id}"
            )
        if view is None:  # the view it acted on, if any
            view = None if self._view is _UNBOUND else self._view
        elif view is not self._view and not hasattr(view, "local_index"):
            raise TypeError(
                f"view must be a library view or None; got {type(view).__name__} for "
                f"{self.agent_id}"
            )
        # nothing is changed before this line
        counts = self.counts
        count = counts.item(state_next) + 1.0
        counts[state_next] = count
        self._since_refresh += 1
        if self._moves_weights and view is not None and view.version == self._version:
            local = view.local_index.item(state_next)
            if local >= 0:
                weights = self._weights
                old = weights.item(local)
                new = copy_weight(self._offsets.item(local), count / self._count_unit, self._beta)
                weights[local] = new
                if self._far and old != new:
                    self._far_update(view, local, new - old)
        return Experience(state, state_next, reward)

    # ------------------------------------------------------------------ reads (tests, tools)
    @property
    def weights(self) -> np.ndarray:
        """The copy weights of the composed task, shape (n_0,) of the last view (read-only)."""
        out = self._weights.view()
        out.flags.writeable = False
        return out

    @property
    def offsets(self) -> np.ndarray:
        """log w + beta f of every copy at the last recomposition, shape (n_0,) (read-only)."""
        out = self._offsets.view()
        out.flags.writeable = False
        return out

    @property
    def frontier_scale(self) -> float:
        """exp(shift) of the range scaling at the last recomposition."""
        return self._scale

    def desirability_at(self, view: object, state: int) -> np.ndarray:
        """z of the composed task at the next states of ``state``, shape (r,), as ``act`` reads
        it (after the recomposition that ``act`` would do first)."""
        state = self._state(state, "state")
        if view is not self._view:
            self._bind(view)
        if view.version != self._version or self._since_refresh >= self.config.recompose_interval:
            recompose(view, [self], [state])
        return self._targets_z(view, state_table(view, state))

    # ------------------------------------------------------------------ internals
    def _at_targets(self, view: object, table: object) -> tuple:
        """The arguments of :func:`~mlmdp_marl.forager_kernels.target_desirability` at
        ``table``'s next states (``view`` bound)."""
        return (
            self._basis.store if self._basis is not None else _NO_ROWS,
            table.slots,
            self._full(view) if self._far else _EMPTY,
            table.local,
            table.frontier,
            self._weights,
            self._scale,
            self._counts_read,
            table.targets,
            self._optimism,
            self._beta,
            self._count_unit,
        )

    def _targets_z(self, view: object, table: object) -> np.ndarray:
        return target_desirability(*self._at_targets(view, table))

    def _far_update(self, view: object, local: int, change: float) -> None:
        """z += Z[:, local] change: the whole z of a far forager after one weight changed (the
        copies far away keep their exact part from the recomposition's solve)."""
        if self._full_z is None:
            return  # solved whole when next read
        column = basis_rows(view.layers[0], columns=True).rows(np.array([local]))[0]
        self._full_z = self._full_z + column * change

    def _full(self, view: object) -> np.ndarray:
        """z = Z w + s z_frontier solved whole (a far forager), shape (n_0,)."""
        if self._full_z is None:
            self._full_z = solved_desirability(view.layers[0], self._weights, self._scale)
        return self._full_z

    def _follow_shared_counts(self, view: object) -> None:
        """Count scope "shared": the weights follow every forager's visits, by the same rule."""
        counts = view.shared_counts[view.layers[0].states] / self._count_unit
        self._weights = copy_weights(self._offsets[None], counts[None], self._beta)[0]
        self._full_z = None  # a far forager's z is solved whole when next read

    def _count_source(self, view: object) -> np.ndarray:
        return view.shared_counts if self.config.count_scope == "shared" else self.counts

    def _state(self, observation: object, name: str) -> int:
        return check_state(observation, name, self.n_states, self.agent_id)

    def _bind(self, view: object) -> None:
        """Check a view seen for the first time."""
        if not hasattr(view, "neighbours") or not hasattr(view, "version"):
            raise TypeError(
                f"view must be a library view (SharedTaskLibrary.view()); got "
                f"{type(view).__name__} for {self.agent_id}"
            )
        if view.n_states != self.n_states:
            raise ValueError(
                f"view has {view.n_states} states; {self.agent_id} has {self.n_states}"
            )
        self._view = view
        base = view.layers[0] if view.layers else None
        self._tables = base._cache.setdefault("state_tables", {}) if base is not None else None
        self._basis = basis_rows(base) if base is not None else None
        self._optimism = float(view.config.frontier_optimism)
        self._counts_read = self._count_source(view)


def _checked_reward(reward: object, agent_id: str) -> float:
    """``reward`` as a finite float, or a TypeError/ValueError naming it."""
    if isinstance(reward, (bool, np.bool_)) or not isinstance(reward, (int, float, np.number)):
        raise TypeError(f"reward must be a number; got {type(reward).__name__} for {agent_id}")
    value = float(reward)
    if not math.isfinite(value):
        raise ValueError(f"reward must be finite; got {reward!r} for {agent_id}")
    return value


def recompose_due(view: object, foragers: Sequence[HierarchicalForager], observations) -> int:
    """Recompose, in batches of one condition and config, every forager due at ``view``.

    A forager is due when the view changed since its last recomposition or it has taken
    ``recompose_interval`` steps since; its ``act`` would recompose it alone, with the same
    result (rows do not depend on their batch), so this only saves per-call overhead.

    Args:
        view: the library view the foragers read.
        foragers: hierarchical foragers of that library (passive ones are skipped).
        observations: (K,) their current observations (state indices).

    Returns:
        the number of foragers recomposed.
    """
    groups: dict[tuple, tuple[list, list]] = {}
    for forager, observation in zip(foragers, observations, strict=True):
        if forager.condition == "passive":
            continue
        if (
            forager._version == view.version
            and forager._since_refresh < forager.config.recompose_interval
        ):
            continue
        state = forager._state(observation, "observation")
        members, states = groups.setdefault((forager.condition, forager.config), ([], []))
        members.append(forager)
        states.append(state)
    for members, states in groups.values():
        recompose(view, members, states)
    return sum(len(members) for members, _ in groups.values())
