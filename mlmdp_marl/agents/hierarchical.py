"""HierarchicalForager: the paper's online agent acting through a shared library view.

The forager owns its position-independent state (visit counts, its generator, its composed task
and, in the mixture form, its current instruction); the hierarchy itself is read from the view
(``shared_library.LibraryView``) and grown only by the library from the experience ``observe``
returns.

Conditions (spec G.1, F.6):

=========  =========================================================================
passive    a = p (the reference random walk)
explore    count-based exploration only (E22): flat copy weights
hier       the hierarchy without base-layer novelty (novelty only at higher layers)
online     exploration and hierarchy together (the paper's agent)
=========  =========================================================================

Forms (``config.hierarchy``): ``"weights"`` composes the lower task by multiplying its copy
weights with the higher layer's desirability (spec I.4); ``"mixture"`` is the paper's Eq. 2 with
the hierarchical component a_hl driven by the instruction (E17) of an activated subtask (D.5).
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Callable
from functools import reduce as _reduce
from math import isfinite
from operator import add as _add_float
from operator import mul as _mul

import numpy as np

from mlmdp_marl.agents.base import as_generator, check_agent_id
from mlmdp_marl.experience import Experience
from mlmdp_marl.online import layer_desirability
from mlmdp_marl.policies import controlled_row, novelty_log_weights, sample_index

__all__ = ["CONDITIONS", "HierarchicalForager"]

CONDITIONS = ("passive", "explore", "hier", "online")
DENSE_LIMIT = 3000  # base layers up to this size use a shared dense basis once stable
STABLE_STEPS = 25  # own steps a base model must last before its dense basis is formed
_FAST_ROW = 7  # numpy sums rows of up to 7 floats left to right: the fast path does the same
_INT64 = np.int64
# the ufuncs behind ndarray.sum, /, *, + and np.cumsum on float64 vectors (same loops, no wrappers)
_sum = np.add.reduce
_cumsum = np.add.accumulate
_add, _multiply, _divide = np.add, np.multiply, np.divide
_UNBOUND = object()  # no view seen yet
_tuple_new = tuple.__new__


def _draw(weights: list, rng: np.random.Generator, total: float = 1.0) -> int:
    """:func:`~mlmdp_marl.policies.sample_index` of ``weights / total`` for a short list of
    floats: the same cumulative sums (np.cumsum adds left to right), the same single
    ``rng.random()`` and the same search (numpy's where an entry is negative, as
    sample_index; bisect, its equal on sorted sums, elsewhere). ``total`` > 0 divides every
    entry first (1.0: the weights as they are, x / 1.0 == x)."""
    running = weights[0] / total
    cumulative = [running]
    negative = running < 0.0
    for weight in weights[1:]:
        entry = weight / total
        if entry < 0.0:
            negative = True
        running += entry
        cumulative.append(running)
    target = rng.random() * running
    if negative:  # not sorted: leave the search to numpy, as sample_index does
        index = int(np.searchsorted(np.array(cumulative), target, side="right"))
    else:
        index = bisect_right(cumulative, target)
    last = len(cumulative) - 1
    return index if index < last else last


LOG_TOP = 709.0
"""Largest log copy weight after a shift (exp(709) < float64's max)."""
LOW_DESIRABILITY = 1e-100
"""Below this, the desirability at the forager's own state is brought back to 1 (_in_range)."""
FLUSH_NATS = 80.0
"""Copy weights below exp(-80) of the forager's own desirability are set to 0 (_in_range)."""


def _in_range(
    log_weights: np.ndarray,
    solve: Callable[[np.ndarray, float], np.ndarray],
    here: int,
    near_max: float,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Copy weights whose desirability is in floating-point range at the forager's state.

    z = Z w is linear in the copy weights, so multiplying every weight (and the frontier's
    desirability) by one factor exp(shift) changes no policy: a = p z / G[z]. With the weights
    normalised at their global maximum (E22, spec I.4), a forager far, in nats, from the most
    desirable copies sees z below 1e-300 or 0 around it (on 100 rooms, z ~ 1e-310 at the
    forager) and its policy turns to noise. So when z at ``here`` is below
    ``LOW_DESIRABILITY`` the weights are shifted up: to bring z there to 1, but never past
    exp(LOG_TOP) for the largest weight; if z there was 0, the largest weight is put at
    exp(LOG_TOP) and z solved again; if it is still 0, the weights are shifted by
    ``-near_max`` (the forager's own subtask's largest log weight) and clipped at exp(LOG_TOP)
    (only then does the shift change the policy: copies more than ~1,400 nats above the
    forager's own look equally desirable). Last, weights below exp(-FLUSH_NATS) of z at
    ``here`` are set to 0: they change z near the forager by less than that factor, and they
    kept the products of Z w in the subnormal range (several times slower).

    Args:
        log_weights: log copy weights, shape (n,).
        solve: ``solve(weights, frontier_scale)`` -> z, shape (n,).
        here: the forager's state (local index).
        near_max: the largest log weight of the forager's own subtask.

    Returns:
        (log weights, frontier scale = exp(shift) clipped at exp(LOG_TOP), z).
    """
    z = solve(np.exp(log_weights), 1.0)
    value = float(z[here])
    shift = 0.0
    log_z_here = float(np.log(value)) if value > 0 else 0.0  # after the shift
    if value < LOW_DESIRABILITY:
        finite = log_weights[np.isfinite(log_weights)]
        top = float(finite.max()) if finite.size else 0.0
        if value > 0:
            shift = min(-float(np.log(value)), LOG_TOP - top)
            log_z_here += shift
        else:
            shift = LOG_TOP - top
            z = solve(np.exp(log_weights + shift), float(np.exp(min(shift, LOG_TOP))))
            value = float(z[here])
            if value > 0:
                log_z_here = float(np.log(value))
            elif np.isfinite(near_max):
                shift = -float(near_max)  # the forager's best own copy at weight 1
                log_z_here = 0.0
    floor = log_z_here - FLUSH_NATS
    shifted = np.minimum(log_weights + shift, LOG_TOP) if shift else log_weights
    flush = shifted < floor
    if shift == 0.0 and not flush.any():
        return log_weights, 1.0, z
    if shifted is log_weights:
        shifted = shifted.copy()
    shifted[flush] = -np.inf
    scale = float(np.exp(min(shift, LOG_TOP)))
    return shifted, scale, solve(np.exp(shifted), scale)


def layer_positions(view: object, local: int) -> list[int | None]:
    """The most likely state at every layer of a forager at layer-0 ``local`` (-1: unmodelled).

    Layer l >= 1: argmax of the soft occupancy ``p_l = p_{l-1} occupancy_{l-1}`` (``p_1`` is the
    occupancy row of ``local``, or the column sums when it is unmodelled); ``None`` where ``p_l``
    is empty or all zero. Shape: one entry per layer of ``view``.
    """
    positions: list[int | None] = [local if local >= 0 else None]
    p = None
    for layer in range(1, len(view.layers)):
        occupancy = view.occupancy[layer - 1]
        if p is None:
            p = occupancy[local] if local >= 0 else occupancy.sum(axis=0)
        else:
            p = p @ occupancy
        positions.append(int(np.argmax(p)) if p.size and p.max() > 0 else None)
    return positions


class HierarchicalForager:
    """An LMDP forager using the online hierarchy of a shared library.

    Args:
        agent_id: the forager's name (e.g. ``"forager_0"``).
        n_states: number of base states of the environment.
        condition: one of :data:`CONDITIONS`.
        rng: a ``np.random.Generator`` or an int seed.

    ``act(observation, view)`` returns an action in 0..4; ``observe(...)`` returns an
    :class:`~mlmdp_marl.experience.Experience` for the library.
    """

    def __init__(
        self, agent_id: str, n_states: int, *, condition: str = "online", rng: object = None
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
        self.condition = condition
        self.n_states = int(n_states)
        self.rng = as_generator(rng)
        self.counts = np.zeros(self.n_states)
        self._version = -1
        self._since_refresh = 0
        self._weights = np.zeros(0)
        self._desirability = np.zeros(0)
        self._instruction: np.ndarray | None = None
        self._hl_desirability: np.ndarray | None = None
        self.activations = 0
        self._stale = False
        self._here = 0  # the state at the last recomposition: the reference of _in_range
        self._frontier_scale = 1.0  # exp(shift) of the base copy weights (see _in_range)
        self._higher_scale = 1.0  # the same at layer 1 (mixture form's activation)
        self._base_stamp: tuple | None = None
        self._base_age = 0
        self._dense: np.ndarray | None = None
        self._reset_caches()

    # Per-step caches: pure functions of the view, the library's constant tables and the
    # current instruction. None of them changes a float or a draw; they are dropped when the
    # forager is copied or pickled (a view holds factorisations that do not pickle).
    _CACHES = (
        "_view",
        "_rows",
        "_static",
        "_static_rows",
        "_interval",
        "_passive",
        "_mixture",
        "_alpha",
        "_decay",
        "_column",
        "_mix",
        "_instruction_key",
        "_tails",
        "_z_subtasks",
    )

    def _reset_caches(self) -> None:
        self._view: object = _UNBOUND  # the view the caches below were built for
        self._rows: dict[int, tuple] = {}  # state -> row (see _row), for self._view
        self._static: tuple | None = None  # the library's neighbour tables of _static_rows
        self._static_rows: list | None = None
        self._interval = 0
        self._passive = self.condition == "passive"
        self._mixture = False
        self._alpha = 0.0
        self._decay: float | None = None  # exp(-beta_f) of _update_count
        self._column: np.ndarray | None = None  # scratch of the rank-one update
        self._mix: dict | None = None  # per-view constants of the mixture form
        self._instruction_key: object = None  # the instruction whose _tails are cached
        self._tails: dict = {}
        self._z_subtasks: np.ndarray | None = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for name in self._CACHES:
            state.pop(name, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._reset_caches()

    # ------------------------------------------------------------------ contract
    def act(self, observation: object, view: object) -> int:
        """Sample a next state from the composite policy at ``observation``; return its action."""
        kind = type(observation)
        if kind is _INT64 or kind is int:
            state = int(observation)
            if not 0 <= state < self.n_states:
                self._state(observation, "observation")  # raises
        else:
            state = self._state(observation, "observation")
        if view is not self._view:
            self._bind(view)
        row = self._rows.get(state)
        if row is None:
            row = self._row(view, state)
        n, probs, actions, index, modelled, _, _, _ = row
        if self._passive:
            # a = p: the composed task is never read, so it is not recomposed either
            if n > _FAST_ROW:
                return int(actions[sample_index(row[6], self.rng)])
            return actions[_draw(probs, self.rng)]
        if view.version != self._version or self._since_refresh >= self._interval:
            self._here = state
            self._refresh(view)
        if self._stale:
            self._desirability = self._base_desirability(view.layers[0])
            self._stale = False
        if n > _FAST_ROW:
            return self._act_arrays(view, state)
        # z at the next states (_neighbour_desirability), then a = p z / G[z] (controlled_row)
        desirability = self._desirability
        if modelled and desirability.size:
            z = desirability[index].tolist()
        else:
            z = self._frontier_row(view, row, desirability)
        weights = list(map(_mul, probs, z))  # p * z: z has one entry per row entry
        total = _reduce(_add_float, weights)  # left to right, as the loop numpy runs
        if not total > 0 or not isfinite(total):
            total = _reduce(_add_float, probs)
            weights = probs
        if not self._mixture and self._alpha == 0.0:  # 0 p + 1 e = e exactly (e >= +0)
            return actions[_draw(weights, self.rng, total)]  # e = weights / total
        explore = [w / total for w in weights]
        if self._mixture:
            return actions[self._mixture_fast(view, state, row, explore)]
        alpha = self._alpha
        beta = 1.0 - alpha
        return actions[
            _draw([alpha * p + beta * e for p, e in zip(probs, explore, strict=True)], self.rng)
        ]

    def _act_arrays(self, view: object, state: int) -> int:
        """act after the refresh with numpy rows (rows longer than _FAST_ROW)."""
        cfg = view.config
        targets = view.neighbours[state]
        probs = view.neighbour_probs[state]
        if self.condition == "passive":
            return int(view.neighbour_actions[state][sample_index(probs, self.rng)])
        z = self._neighbour_desirability(view, targets)
        explore = controlled_row(probs, z)
        if cfg.hierarchy == "mixture" and self.condition in ("hier", "online"):
            choice = self._mixture_choice(view, state, targets, probs, explore)
        else:
            alpha = cfg.passive_weight
            behaviour = alpha * probs + (1.0 - alpha) * explore
            choice = sample_index(behaviour, self.rng)
        return int(view.neighbour_actions[state][choice])

    def observe(
        self,
        observation: object,
        action: int,
        reward: float,
        observation_next: object,
        view: object = None,
    ) -> Experience:
        """Count the visit to ``observation_next`` and return the transition for the library."""
        n = self.n_states
        kind = type(observation)  # int first: comparing numpy scalars costs more
        state = int(observation) if kind is _INT64 or kind is int else -1
        if not 0 <= state < n:
            state = self._state(observation, "observation")
        kind = type(observation_next)
        state_next = int(observation_next) if kind is _INT64 or kind is int else -1
        if not 0 <= state_next < n:
            state_next = self._state(observation_next, "observation_next")
        self.counts[state_next] += 1.0
        self._base_age += 1
        if view is not None and self._version == view.version and self._weights.size:
            self._update_count(view, state_next)
        self._since_refresh += 1
        # the record, built as Experience(...) would be, without the named tuple's Python __new__
        return _tuple_new(Experience, (state, state_next, float(reward)))

    # ------------------------------------------------------------------ internals
    def _state(self, observation: object, name: str) -> int:
        if isinstance(observation, (bool, np.bool_)) or not isinstance(
            observation, (int, np.integer)
        ):
            if (
                isinstance(observation, np.ndarray)
                and observation.shape == ()
                and (np.issubdtype(observation.dtype, np.integer))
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
        """Check a view seen for the first time and key the per-view caches on it."""
        if not hasattr(view, "neighbours") or not hasattr(view, "version"):
            raise TypeError(
                f"view must be a library view (SharedTaskLibrary.view()); got "
                f"{type(view).__name__} for {self.agent_id}"
            )
        cfg = view.config
        self._view = view
        self._rows = {}
        self._interval = cfg.higher_interval
        self._passive = self.condition == "passive"
        self._mixture = cfg.hierarchy == "mixture" and self.condition in ("hier", "online")
        self._alpha = cfg.passive_weight
        self._decay = None
        self._mix = None
        self._instruction_key = None
        static = (view.neighbours, view.neighbour_probs, view.neighbour_actions)
        if self._static is None or any(
            a is not b for a, b in zip(static, self._static, strict=True)
        ):
            self._static = static
            self._static_rows = [None] * len(view.neighbours)

    def _row(self, view: object, state: int) -> tuple:
        """The cached row of ``state`` for this view: (n, probs, actions, local index array,
        all next states modelled, targets, probs array); floats and ints as Python numbers."""
        static = self._static_rows[state]
        if static is None:
            targets = view.neighbours[state]
            probs = view.neighbour_probs[state]
            static = (
                targets.size,
                probs.tolist(),
                [int(a) for a in view.neighbour_actions[state]],
                targets,
                probs,
            )
            self._static_rows[state] = static
        n, probs_list, actions, targets, probs = static
        local = np.asarray(view.local_index[targets])
        modelled = bool((local >= 0).all())
        own = int(view.local_index[state])
        row = (n, probs_list, actions, local if modelled else None, modelled, targets, probs, own)
        self._rows[state] = row
        return row

    def _frontier_row(self, view: object, row: tuple, desirability: np.ndarray) -> list:
        """_neighbour_desirability for a row with a frontier state (or no model), as floats."""
        return self._neighbour_desirability(view, row[5]).tolist()

    def _counts(self, view: object) -> np.ndarray:
        return view.shared_counts if view.config.count_scope == "shared" else self.counts

    def _refresh(self, view: object) -> None:
        """Recompose the task when the model changed or every ``higher_interval`` steps."""
        if self._version == view.version and self._since_refresh < view.config.higher_interval:
            return
        self._version = view.version
        self._since_refresh = 0
        if not view.layers:
            self._weights = np.zeros(0)
            self._desirability = np.zeros(0)
            return
        base = view.layers[0]
        self._prepare_base(view, base)
        log_w = self._task_log_weights(view, base)
        self._frontier_scale = 1.0
        here = int(view.local_index[self._here])
        if here >= 0:

            def solve(weights: np.ndarray, scale: float) -> np.ndarray:
                self._weights, self._frontier_scale = weights, scale
                return self._base_desirability(base)

            log_w, self._frontier_scale, z = _in_range(
                log_w, solve, here, self._near_max(view, log_w, here)
            )
            self._weights = np.exp(log_w)
            self._desirability = z
        else:
            self._weights = np.exp(log_w)
            self._desirability = self._base_desirability(base)
        self._composed()

    def _prepare_base(self, view: object, base: object) -> None:
        """Track the base model's age and take its shared dense basis once it is stable."""
        if view.base_stamp != self._base_stamp or (
            self._dense is not None and self._dense.shape[0] != base.n_interior
        ):
            self._base_stamp, self._base_age, self._dense = view.base_stamp, 0, None
        if (
            self._dense is None
            and base.n_interior <= DENSE_LIMIT
            and (self._base_age >= STABLE_STEPS or base.copy_basis is not None)
        ):
            self._dense = base.dense_basis()  # shared by every forager of this model

    def _task_log_weights(self, view: object, base: object) -> np.ndarray:
        """The base copy weights' logs before _in_range: novelty (E22) and, in the weights
        form, the higher layers' instruction factor (spec I.4); shape (n_interior,)."""
        cfg = view.config
        counts = self._counts(view)[base.states]
        base_sharpness = 0.0 if self.condition == "hier" else cfg.novelty_sharpness
        log_w = novelty_log_weights(counts, base_sharpness)
        use_weights_form = cfg.hierarchy == "weights" and self.condition in ("hier", "online")
        if use_weights_form:
            log_w = log_w + self._instruction_log_factor(view, counts)
        return log_w

    def _composed(self) -> None:
        """A fresh composed task: nothing stale, no instruction yet (mixture form)."""
        self._stale = False
        self._instruction = None
        self._hl_desirability = None

    def _base_desirability(self, base: object) -> np.ndarray:
        """z = Z w + s z_frontier at the base layer, s = exp(shift) of the weights (_in_range)."""
        if self._dense is not None:
            return self._dense @ self._weights + self._frontier_scale * base.frontier_desirability
        z = layer_desirability(base, self._weights)
        if self._frontier_scale != 1.0:
            z = z + (self._frontier_scale - 1.0) * base.frontier_desirability
        return z

    @staticmethod
    def _near_max(view: object, log_w: np.ndarray, here: int) -> float:
        """The largest log copy weight of the subtask the forager's state belongs to most."""
        membership = view.membership[0] if view.membership else None
        if membership is None or membership.shape[1] == 0 or membership.shape[0] != log_w.size:
            return float(log_w[here])
        column = membership[:, int(np.argmax(membership[here]))]
        pool = log_w[column >= 0.5 * column.max()]
        finite = pool[np.isfinite(pool)]
        return float(finite.max()) if finite.size else float(log_w[here])

    def _higher_positions(self, view: object) -> list[int | None]:
        """This forager's most likely state at every layer (soft occupancy, top = argmax)."""
        return layer_positions(view, int(view.local_index[self._here]))

    def _higher_desirabilities(self, view: object, counts: np.ndarray) -> list[np.ndarray | None]:
        """u^l for every layer l >= 1, top-down (weights form at every layer, spec I.4).

        Each layer's copy weights are shifted so that the forager's own state there has weight
        one (:func:`_in_range`): u is then relative to the forager's position, and rooms far from
        it cannot underflow the part of u that the forager's next steps depend on.
        """
        cfg = view.config
        layers = view.layers
        occupancy = [counts]
        for layer in range(1, len(layers)):
            occupancy.append(view.occupancy[layer - 1].T @ occupancy[layer - 1])
        positions = self._higher_positions(view)
        u: list[np.ndarray | None] = [None] * len(layers)
        for layer in range(len(layers) - 1, 0, -1):
            model = layers[layer]
            log_w = novelty_log_weights(occupancy[layer], cfg.higher_novelty_sharpness)
            if (
                layer + 1 < len(layers)
                and u[layer + 1] is not None
                and (view.n_subtasks(layer) >= 2)
            ):
                log_w = log_w + self._composed_log_factor(
                    view.membership[layer], u[layer + 1], cfg.instruction_sharpness
                )
            here = positions[layer]
            scale = 1.0
            if here is None:
                z = layer_desirability(model, np.exp(log_w))
            else:

                def solve(weights: np.ndarray, factor: float, model=model) -> np.ndarray:
                    z = layer_desirability(model, weights)
                    return z + (factor - 1.0) * model.frontier_desirability if factor != 1 else z

                log_w, scale, z = _in_range(log_w, solve, here, float(log_w[here]))
            u[layer] = z
            if layer == 1:
                self._higher_scale = scale
        return u

    @staticmethod
    def _composed_log_factor(membership: np.ndarray, upper: np.ndarray, kappa: float):
        """kappa log(D u / max D u) per lower state (spec I.4), <= 0.

        Not floored near exp(-700): far rooms keep their order (_in_range brings the part near
        the forager back into range); only a zero drive is floored, at -1e5.
        """
        drive = membership @ upper
        peak = drive.max() if drive.size else 0.0
        if not peak > 0:
            return np.zeros(membership.shape[0])
        with np.errstate(divide="ignore"):
            return kappa * np.maximum(np.log(drive / peak), -1e5 / max(kappa, 1.0))

    def _instruction_log_factor(self, view: object, counts: np.ndarray) -> np.ndarray:
        if len(view.layers) < 2 or view.n_subtasks(0) < 2:
            return np.zeros(counts.size)
        u = self._higher_desirabilities(view, counts)
        return self._composed_log_factor(
            view.membership[0], u[1], view.config.instruction_sharpness
        )

    def _update_count(self, view: object, state_next: int) -> None:
        """Incremental (E22) update of the composed desirability after one visit."""
        if self._decay is None or view is not self._view:
            if self.condition == "hier":  # no base-layer novelty: nothing to update
                return
            self._decay = float(np.exp(-view.config.novelty_sharpness))
        local = view.local_index.item(state_next)
        if local < 0:
            return
        weights = self._weights
        old = weights.item(local)
        if old == 0.0:  # a flushed copy: 0 * decay = 0, and z + Z[:, local] * 0 = z (z >= +0)
            return
        new = old * self._decay
        weights[local] = new
        dense = self._dense
        if dense is not None:  # rank-one update of z = Z w + z_frontier (E9)
            column = self._column
            if column is None or column.size != dense.shape[0]:
                column = self._column = np.empty(dense.shape[0])
            np.multiply(dense[:, local], new - old, out=column)
            self._desirability += column
        else:
            self._stale = True

    def _neighbour_desirability(self, view: object, targets: np.ndarray) -> np.ndarray:
        """z at the next states; a state not yet modelled is frontier, worth ``frontier_optimism``
        discounted by this forager's visits to it (as its copy weight would be, E22)."""
        local = view.local_index[targets]
        cfg = view.config
        sharpness = 0.0 if self.condition == "hier" else cfg.novelty_sharpness
        frontier = (
            cfg.frontier_optimism
            * self._frontier_scale
            * np.exp(-sharpness * self._counts(view)[targets])
        )
        if self._desirability.size == 0:
            return frontier
        return np.where(local >= 0, self._desirability[np.maximum(local, 0)], frontier)

    # ------------------------------------------------------------------ mixture form (Eq. 2)
    def _mixture_constants(self, view: object) -> dict:
        """What _mixture_choice recomputes every step but only depends on the view."""
        cfg = view.config
        alphas = np.array(cfg.mixture_weights)
        if self.condition == "hier":
            alphas = np.array([alphas[0], 0.0, alphas[2]])
        alphas = alphas / alphas.sum()
        ready = (
            view.subtask_basis is not None
            and len(view.layers) >= 2
            and view.n_subtasks(0) >= 2
            and view.subtask_basis.shape[0] == view.layers[0].n_interior
        )
        mix = {
            "alphas": alphas,
            "a0": alphas[0].item(),
            "a1": alphas[1].item(),
            "ready": ready,
            "n_subtasks": view.n_subtasks(0) if ready else 0,
            "access": {},  # own local index -> (norm, access / norm, access)
            "zero_tails": {},  # own local index -> access / norm * exp(0) (fresh instruction)
            "ones": None,  # subtask_basis @ ones (z_hl of a fresh instruction)
            "buffers": {},  # (n targets, n subtasks) -> work arrays
        }
        self._mix = mix
        return mix

    def _mixture_fast(self, view: object, state: int, row: tuple, explore: list) -> int:
        """_mixture_choice with the view's constants cached and the short rows as floats.

        Every float is formed by the same operation on the same operands as in
        :meth:`_mixture_choice`; the long rows (targets + subtasks) stay numpy arrays, summed by
        numpy, and the draw is :func:`sample_index` on the same values.
        """
        mix = self._mix if self._mix is not None else self._mixture_constants(view)
        n, probs = row[0], row[1]
        a0, a1 = mix["a0"], mix["a1"]
        physical = [a0 * p + a1 * e for p, e in zip(probs, explore, strict=True)]
        local = row[7]
        alphas = mix["alphas"]
        if not (mix["ready"] and local >= 0) or alphas[2] == 0:
            total = physical[0]
            for x in physical[1:]:
                total += x
            return _draw([x / total for x in physical], self.rng)
        entry = mix["access"].get(local)
        if entry is None:
            access = view.access[0][local]
            norm = 1.0 + access.sum()
            entry = mix["access"][local] = (norm, access / norm, access)
        norm, scaled, access = entry
        size = mix["n_subtasks"]
        if access.size != size:  # not the shapes _mixture_choice expects: let it decide
            return self._mixture_choice(view, state, row[5], row[6], np.array(explore))
        if self._instruction is None:
            self._instruction = np.zeros(size)
            ones = mix["ones"]
            if ones is None:
                ones = mix["ones"] = view.subtask_basis @ np.ones(size)
            self._hl_desirability = ones
            self._instruction_key = None
        # z_hl at the next states (_hl_targets)
        hl_z = self._hl_desirability
        if row[4] and hl_z.size:
            z_targets = hl_z[row[3]].tolist()
        else:
            z_targets = self._hl_targets(view, row[5]).tolist()
        # the subtask part of the mass, access / norm * exp(instruction / T), cached per
        # instruction (a fresh instruction is zeros: cached per view)
        instruction = self._instruction
        if instruction is not self._instruction_key:
            self._instruction_key = instruction
            fresh = not instruction.any() and instruction.size == size
            self._tails = mix["zero_tails"] if fresh else {}
            self._z_subtasks = None
        tail = self._tails.get(local)
        if tail is None:
            if self._z_subtasks is None:
                self._z_subtasks = np.exp(np.clip(instruction / view.config.temperature, -700, 700))
            tail = self._tails[local] = scaled * self._z_subtasks
        # mass -> hl -> mixed -> mixed / sum -> sample_index, in place in per-shape buffers
        buffers = mix["buffers"].get((n, size))
        if buffers is None:
            width = n + size  # base keeps zeros after the targets (never written there)
            buffers = (np.empty(width), np.zeros(width), np.empty(width))
            mix["buffers"][(n, size)] = buffers
        mass, base, cumulative = buffers
        mass[:n] = [p / norm * z for p, z in zip(probs, z_targets, strict=True)]
        mass[n:] = tail
        total = _sum(mass)
        if total > 0:
            _divide(mass, total, out=mass)  # hl
        else:
            mass[:n] = row[6]
            mass[n:] = 0 * access
        base[:n] = physical
        _multiply(mass, alphas[2], out=mass)
        _add(base, mass, out=mass)  # mixed
        _divide(mass, _sum(mass), out=mass)
        _cumsum(mass, out=cumulative)
        target = self.rng.random() * cumulative[-1]
        choice = int(cumulative.searchsorted(target, side="right"))
        if choice > n + size - 1:
            choice = n + size - 1
        if choice >= n:  # a subtask state: activate the higher layer (D.5 step 3)
            self._activate(view, choice - n)
            self.activations += 1
            probs_array = row[6]
            z_targets = self._hl_targets(view, row[5])
            hl_physical = probs_array * z_targets
            hl_physical = hl_physical / hl_physical.sum() if hl_physical.sum() > 0 else probs_array
            mixed = np.array(physical) + alphas[2] * hl_physical
            choice = sample_index(mixed / mixed.sum(), self.rng)
        return choice

    def _mixture_choice(self, view, state, targets, probs, explore) -> int:
        cfg = view.config
        alphas = np.array(cfg.mixture_weights)
        if self.condition == "hier":
            alphas = np.array([alphas[0], 0.0, alphas[2]])
        alphas = alphas / alphas.sum()
        physical = alphas[0] * probs + alphas[1] * explore
        local = view.local_index[state]
        ready = (
            view.subtask_basis is not None
            and local >= 0
            and len(view.layers) >= 2
            and view.n_subtasks(0) >= 2
            and view.subtask_basis.shape[0] == view.layers[0].n_interior
        )
        if not ready or alphas[2] == 0:
            return sample_index(physical / physical.sum(), self.rng)
        access = view.access[0][local]
        norm = 1.0 + access.sum()
        if self._instruction is None:
            self._instruction = np.zeros(view.n_subtasks(0))
            self._hl_desirability = view.subtask_basis @ np.ones(view.n_subtasks(0))
        z_targets = self._hl_targets(view, targets)
        z_subtasks = np.exp(np.clip(self._instruction / cfg.temperature, -700, 700))
        mass = np.concatenate([probs / norm * z_targets, access / norm * z_subtasks])
        hl = mass / mass.sum() if mass.sum() > 0 else np.concatenate([probs, 0 * access])
        mixed = np.concatenate([physical, np.zeros(access.size)]) + alphas[2] * hl
        choice = sample_index(mixed / mixed.sum(), self.rng)
        if choice >= targets.size:  # a subtask state: activate the higher layer (D.5 step 3)
            self._activate(view, choice - targets.size)
            self.activations += 1
            z_targets = self._hl_targets(view, targets)
            hl_physical = probs * z_targets
            hl_physical = hl_physical / hl_physical.sum() if hl_physical.sum() > 0 else probs
            mixed = physical + alphas[2] * hl_physical
            choice = sample_index(mixed / mixed.sum(), self.rng)
        return choice

    def _hl_targets(self, view, targets):
        local = view.local_index[targets]
        z = self._hl_desirability
        frontier = view.config.frontier_optimism * (z.max() if z.size else 1.0)
        return np.where(local >= 0, z[np.maximum(local, 0)], frontier)

    def _activate(self, view, subtask: int) -> None:
        """Instruction (E17) from the higher layer at ``subtask``; recompose z_hl (E9)."""
        cfg = view.config
        counts = self._counts(view)[view.layers[0].states]
        higher = view.layers[1]
        u = self._higher_desirabilities(view, counts)[1]
        passive = np.asarray(higher.interior_dynamics)[subtask]
        frontier = higher.frontier_mass[subtask]
        weights = np.concatenate(
            [passive * u, [frontier * cfg.frontier_optimism * self._higher_scale]]
        )
        controlled = weights / weights.sum() if weights.sum() > 0 else np.append(passive, frontier)
        instruction = cfg.instruction_scale * (controlled[:-1] - passive)
        self._instruction = instruction
        self._hl_desirability = view.subtask_basis @ np.exp(
            np.clip(instruction / cfg.temperature, -700, 700)
        )
