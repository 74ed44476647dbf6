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
weights with the higher layer's desirability (``docs/algorithm.md``); ``"mixture"`` is the
paper's Eq. 2 with the hierarchical component driven by the instruction (E17) of an
activated subtask (:mod:`mlmdp_marl.agents.mixture`).

A recomposition (every ``higher_interval`` own steps, and whenever the view changes) fixes
each copy's *offset*, ``log w_j = offset_j - beta f_j``; between recompositions a visit
changes one weight by that same formula (:func:`~mlmdp_marl.forager_kernels.copy_weight`).
z is computed only where the policy reads it: at the next states (and, when recomposing, at
the forager's own state), from rows of the copy basis solved on demand
(:mod:`mlmdp_marl.agents.tables`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from mlmdp_marl.agents.base import as_generator, check_agent_id
from mlmdp_marl.agents.config import ForagerConfig
from mlmdp_marl.agents.tables import basis_rows, row_store, state_table
from mlmdp_marl.experience import Experience
from mlmdp_marl.forager_kernels import (
    LOG_TOP,
    LOW_DESIRABILITY,
    composed_log_factor,
    copy_weight,
    copy_weights,
    draw_index,
    layer_desirabilities,
    next_state_index,
    novelty_log_weights,
    range_scaled,
    row_products,
    target_desirability,
)
from mlmdp_marl.online import layer_desirability

__all__ = ["CONDITIONS", "HierarchicalForager", "layer_positions", "recompose"]

CONDITIONS = ("passive", "explore", "hier", "online")
_INT64 = np.int64
_EMPTY = np.zeros(0)
_UNBOUND = None.__class__  # no view seen yet (a sentinel no view can be)


def base_sharpness(condition: str, config: ForagerConfig) -> float:
    """beta of the base layer's copy weights: none for the "hier" condition."""
    return 0.0 if condition == "hier" else float(config.novelty_sharpness)


def composes_weights(condition: str, config: ForagerConfig) -> bool:
    """True if the higher layers multiply the base copy weights (the weights form)."""
    return config.hierarchy == "weights" and condition in ("hier", "online")


def layer_positions(view: object, here: np.ndarray) -> list[np.ndarray]:
    """Each forager's most likely state at every layer, from its layer-0 state (-1: none).

    Layer l >= 1: argmax of the soft occupancy ``p_l = p_{l-1} O_{l-1}`` (O = column-normalised
    D; ``p_1`` is the occupancy row of the forager's state, or the column sums when the state
    is not modelled); -1 where ``p_l`` is empty or all zero.

    Args:
        view: a library view.
        here: (K,) local layer-0 states, -1 where not modelled.

    Returns:
        one (K,) int64 array per layer of ``view``.
    """
    here = np.asarray(here, dtype=np.int64)
    positions = [here]
    p = None
    for layer in range(1, len(view.layers)):
        occupancy = np.ascontiguousarray(view.occupancy[layer - 1])
        if p is None:
            p = np.where((here >= 0)[:, None], occupancy[np.maximum(here, 0)], occupancy.sum(0))
        else:
            p = row_products(np.ascontiguousarray(p), occupancy)
        if p.shape[1] == 0:
            positions.append(np.full(here.size, -1, dtype=np.int64))
            continue
        best = np.argmax(p, axis=1).astype(np.int64)
        best[~(p.max(axis=1) > 0)] = -1
        positions.append(best)
    return positions


def _dense_z_here(model: object, here: int) -> Callable[[np.ndarray], Callable]:
    """z_here(shift) of a layer with a dense copy basis, for the log weights given."""
    row = np.asarray(model.copy_basis)[here]
    frontier = float(model.frontier_desirability[here])

    def bind(log_w: np.ndarray) -> Callable[[float], float]:
        return lambda shift: float(row @ np.exp(log_w + shift)) + _scale(shift) * frontier

    return bind


def _scale(shift: float) -> float:
    return math.exp(min(shift, LOG_TOP))


def higher_desirabilities(
    view: object, counts: np.ndarray, here: np.ndarray, config: ForagerConfig
) -> tuple[list, np.ndarray]:
    """u^l of every layer l >= 1, top-down, for K foragers (the weights form at every layer).

    Layer l's copy weights: novelty of the occupancy counts ``f_l = f_{l-1} O_{l-1}`` (beta_h),
    times the layer above's desirability spread by membership (kappa), range-scaled so the
    forager's own state there has z ~ 1.

    Args:
        counts: (K, n_0) visit counts of the base layer's states.
        here: (K,) local base states (-1: not modelled).

    Returns:
        (u: a list with None at layer 0 and (K, n_l) arrays above, the frontier scales at
        layer 1, shape (K,)).
    """
    layers = view.layers
    occupancy = [counts]
    for layer in range(1, len(layers)):
        occupancy.append(
            row_products(occupancy[-1], np.ascontiguousarray(view.occupancy[layer - 1]))
        )
    positions = layer_positions(view, here)
    u: list = [None] * len(layers)
    scale_one = np.ones(counts.shape[0])
    for layer in range(len(layers) - 1, 0, -1):
        model = layers[layer]
        log_w = novelty_log_weights(occupancy[layer], config.higher_novelty_sharpness)
        if layer + 1 < len(layers) and view.n_subtasks(layer) >= 2:
            log_w = log_w + composed_log_factor(
                np.ascontiguousarray(view.membership[layer]),
                u[layer + 1],
                config.instruction_sharpness,
            )
        position = positions[layer]
        scales = np.ones(counts.shape[0])
        for k in np.flatnonzero(position >= 0):
            here_k = int(position[k])
            z_here = _dense_z_here(model, here_k)(log_w[k])
            log_w[k], scales[k] = range_scaled(log_w[k], z_here, float(log_w[k, here_k]))
        u[layer] = layer_desirabilities(
            np.ascontiguousarray(model.copy_basis), model.frontier_desirability, log_w, scales
        )
        if layer == 1:
            scale_one = scales
    return u, scale_one


def near_max(view: object, log_w: np.ndarray, here: int) -> float:
    """The largest finite log copy weight of the subtask the state ``here`` belongs to most
    (its membership column >= half its peak); ``log_w[here]`` without subtasks."""
    membership = view.membership[0] if view.membership else None
    if membership is None or membership.shape[1] == 0 or membership.shape[0] != log_w.size:
        return float(log_w[here])
    column = membership[:, int(np.argmax(membership[here]))]
    pool = log_w[column >= 0.5 * column.max()]
    finite = pool[np.isfinite(pool)]
    return float(finite.max()) if finite.size else float(log_w[here])


def task_log_weights(
    view: object, counts: np.ndarray, here: np.ndarray, condition: str, config: ForagerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The base copy weights' logs before range scaling, (K, n_0), and the layer-1 scales.

    Novelty (E22) and, in the weights form, kappa log(M_0 u^1 / max) from the higher layers.
    """
    log_w = novelty_log_weights(counts, base_sharpness(condition, config))
    scales = np.ones(counts.shape[0])
    if composes_weights(condition, config) and len(view.layers) >= 2 and view.n_subtasks(0) >= 2:
        u, scales = higher_desirabilities(view, counts, here, config)
        log_w = log_w + composed_log_factor(
            np.ascontiguousarray(view.membership[0]), u[1], config.instruction_sharpness
        )
    return log_w, scales


def recompose(view: object, foragers: Sequence[HierarchicalForager], states: Sequence[int]):
    """Recompose the tasks of foragers of one condition and config reading ``view``.

    Every forager's row is computed independently by the same kernels, so a forager's result
    does not depend on the batch it is in. Sets each forager's offsets, copy weights and
    frontier scale, and clears its instruction (mixture form).

    Args:
        view: the library view they all read.
        foragers: K foragers, all with one condition and one config.
        states: (K,) their current base states (global ids).

    Raises:
        ValueError: foragers of different conditions or configs.
    """
    first = foragers[0]
    for forager in foragers[1:]:
        if forager.condition != first.condition or forager.config != first.config:
            raise ValueError("recompose batches foragers of one condition and one config")
    for forager, state in zip(foragers, states, strict=True):
        forager._version = view.version
        forager._since_refresh = 0
        forager._here = int(state)
        forager._instruction = None
        forager._hl_desirability = None
    if not view.layers:
        for forager in foragers:
            forager._offsets = forager._weights = forager._full_z = _EMPTY
            forager._scale = forager._higher_scale = 1.0
        return
    base = view.layers[0]
    counts = np.stack([f._count_source(view)[base.states] for f in foragers])
    here = np.asarray(view.local_index[np.asarray(states, dtype=np.int64)], dtype=np.int64)
    beta = base_sharpness(first.condition, first.config)
    log_w, higher_scales = task_log_weights(view, counts, here, first.condition, first.config)
    scales = np.ones(len(foragers))
    inside = np.flatnonzero(here >= 0)
    rows = basis_rows(base).rows(here[inside]) if inside.size else None
    far = [False] * len(foragers)
    for i, k in enumerate(inside):
        z_here = _base_z_here(base, rows[i], int(here[k]), log_w[k])
        far[k] = z_here is None
        if far[k]:  # the desirable copies are beyond the rows' range: solve whole
            z_here = _solved_z_here(base, int(here[k]), log_w[k])
        log_w[k], scales[k] = range_scaled(log_w[k], z_here, near_max(view, log_w[k], here[k]))
    offsets = log_w + beta * counts
    weights = copy_weights(offsets, counts, beta)
    for k, forager in enumerate(foragers):
        forager._offsets = offsets[k]
        forager._weights = weights[k]
        forager._scale = float(scales[k])
        forager._higher_scale = float(higher_scales[k])
        forager._full_z = None if far[k] else _EMPTY  # None: solve Z w before reading it


def _base_z_here(base: object, row: np.ndarray, here: int, log_w: np.ndarray):
    """z_here(shift) from the copy-basis row at ``here``, or None if z there underflows at
    shift 0 (below ``LOW_DESIRABILITY``: the row's far entries, stored as 0, may matter)."""
    frontier = float(base.frontier_desirability[here])
    if float(row @ np.exp(log_w)) + frontier < LOW_DESIRABILITY:
        return None
    return lambda shift: float(row @ np.exp(log_w + shift)) + _scale(shift) * frontier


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
        self._version = -1
        self._since_refresh = 0
        self._here = 0
        self._offsets = self._weights = _EMPTY
        self._scale = self._higher_scale = 1.0
        self._instruction: np.ndarray | None = None
        self._hl_desirability: np.ndarray | None = None
        self._full_z: np.ndarray | None = _EMPTY
        self._view: object = _UNBOUND

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_view"] = _UNBOUND  # a view holds factorisations, which do not pickle
        return state

    # ------------------------------------------------------------------ contract
    def act(self, observation: object, view: object) -> int:
        """Draw a next state from the composite policy at ``observation``; return its action."""
        state = self._state(observation, "observation")
        if view is not self._view:
            self._bind(view)
        table = state_table(view, state)
        if self.condition == "passive":
            return table.actions[draw_index(table.probs, self.rng.random())]
        if view.version != self._version or self._since_refresh >= self.config.higher_interval:
            recompose(view, [self], [state])
        elif self._shared and self._weights.size:
            self._follow_shared_counts(view)
        if self._mixture:
            from mlmdp_marl.agents.mixture import mixture_choice

            return table.actions[mixture_choice(self, view, table, self._targets_z(view, table))]
        index = next_state_index(
            table.probs,
            row_store(view),
            table.slots,
            self._full(view),
            table.local,
            table.frontier,
            self._weights,
            self._scale,
            self._count_source(view)[table.targets],
            view.config.frontier_optimism,
            self._beta,
            self.config.passive_weight,
            self.rng.random(),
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
        self.counts[state_next] += 1.0
        self._since_refresh += 1
        if (
            self._beta > 0.0
            and not self._shared
            and view is not None
            and view.version == self._version
            and self._weights.size
        ):
            local = int(view.local_index[state_next])
            if local >= 0:
                count = self._count_source(view)[state_next]
                self._weights[local] = copy_weight(self._offsets[local], count, self._beta)
                if self._full_z is not _EMPTY:
                    self._full_z = None  # solved again when next read
        return Experience(state, state_next, float(reward))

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
        if view.version != self._version or self._since_refresh >= self.config.higher_interval:
            recompose(view, [self], [state])
        return self._targets_z(view, state_table(view, state))

    # ------------------------------------------------------------------ internals
    def _targets_z(self, view: object, table: object) -> np.ndarray:
        return target_desirability(
            row_store(view),
            table.slots,
            self._full(view),
            table.local,
            table.frontier,
            self._weights,
            self._scale,
            self._count_source(view)[table.targets],
            view.config.frontier_optimism,
            self._beta,
        )

    def _full(self, view: object) -> np.ndarray:
        """Z w solved whole when the forager is far from its desirable copies, else empty."""
        if self._full_z is None:
            self._full_z = solved_desirability(view.layers[0], self._weights, self._scale)
        return self._full_z

    def _follow_shared_counts(self, view: object) -> None:
        """Count scope "shared": the weights follow every forager's visits, by the same rule."""
        counts = view.shared_counts[view.layers[0].states]
        self._weights = copy_weights(self._offsets[None], counts[None], self._beta)[0]
        if self._full_z is not _EMPTY:
            self._full_z = None

    def _count_source(self, view: object) -> np.ndarray:
        return view.shared_counts if self.config.count_scope == "shared" else self.counts

    def _state(self, observation: object, name: str) -> int:
        kind = type(observation)
        if kind is int or kind is _INT64:
            state = int(observation)
            if 0 <= state < self.n_states:
                return state
        if isinstance(observation, (bool, np.bool_)) or not isinstance(
            observation, (int, np.integer)
        ):
            if (
                isinstance(observation, np.ndarray)
                and observation.shape == ()
                and np.issubdtype(observation.dtype, np.integer)
            ):
                observation = int(observation)
            else:
                raise TypeError(
                    f"{name} must be a state index (observation='index'); got "
                    f"{type(observation).__name__} for {self.agent_id}"
                )
        state = int(observation)
        if not 0 <= state < self.n_states:
            raise ValueError(
                f"{name} must lie in [0, {self.n_states}); got {state} for {self.agent_id}"
            )
        return state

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


def recompose_due(view: object, foragers: Sequence[HierarchicalForager], observations) -> int:
    """Recompose, in batches of one condition and config, every forager due at ``view``.

    A forager is due when the view changed since its last recomposition or it has taken
    ``higher_interval`` steps since; its ``act`` would recompose it alone, with the same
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
            and forager._since_refresh < forager.config.higher_interval
        ):
            continue
        state = forager._state(observation, "observation")
        members, states = groups.setdefault((forager.condition, forager.config), ([], []))
        members.append(forager)
        states.append(state)
    for members, states in groups.values():
        recompose(view, members, states)
    return sum(len(members) for members, _ in groups.values())
