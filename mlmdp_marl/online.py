"""The paper's incremental hierarchy (the paper's section 3), as pure functions on records.

A layer model holds the interior states of one layer, their (estimated) passive dynamics, the
mass that leaves into the *frontier* (states not yet seen, treated as optimistic exits), the
exponentiated interior reward and the desirability basis of the layer's virtual copies (E11).

    layer 0      interior = base states seen so far; rows from the environment's local model.
    layer l + 1  interior = subtask states of layer l; dynamics by (E12-E15) on layer l's model
                 with access ``P_t = alpha D / max D`` (E19) from that layer's NMF factors D.

Growth (docs/algorithm.md, sections 6.2-6.3): every ``k^l`` new states at layer l a subtask is
born (new factor column = mean of the existing ones, all ones for the first), which is a new
interior state of layer l + 1. Fine-tuning (docs/algorithm.md, section 6.4): warm-started KL
multiplicative updates (E21) of ``Z_copies ~ D W``. The target is Z_copies with entries below
``nmf_threshold`` of their column's peak dropped, solved in column blocks and stored sparse
(:func:`copy_basis_target`); the updates are exact KL updates on it and need ``D W`` only at
its entries, so no (n, n) array is ever formed (issue 6).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit
from scipy.sparse.csgraph import reverse_cuthill_mckee

from mlmdp_marl._validation import check_positive_number
from mlmdp_marl.nmf import kl_divergence
from mlmdp_marl.readonly import read_only, read_only_csr

__all__ = [
    "FactorPair",
    "LayerModel",
    "OnlineConfig",
    "SPEC_DEFAULTS",
    "build_base_layer",
    "build_higher_layer",
    "CopyTarget",
    "copy_basis_target",
    "dense_copy_basis",
    "layer_desirability",
    "grow_factors",
    "kl_divergence",
    "refine_factors",
    "subtask_basis",
]

BIRTH_SCOPES = ("library", "creator", "creator_block", "forager", "visits")
"""The values of ``OnlineConfig.birth_scope``."""

SUBTASK_PARTITIONS = ("none", "voronoi", "medoids", "communities")
"""The values of ``OnlineConfig.subtask_partition`` (:mod:`shared_library.partition`)."""

_FLOOR = 1e-300
_BLOCK_ENTRIES = 1 << 21  # float64 entries of one temporary block (16 MiB) in the sparse NMF
_ROW_BLOCK = 64  # most rows of one block of the sampled product D W


def _is_whole(value: object) -> bool:
    """True for an int (not bool) or a finite float with an integral value."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, (int, np.integer)):
        return True
    return isinstance(value, (float, np.floating)) and np.isfinite(value) and value == int(value)


@dataclass(frozen=True)
class OnlineConfig:
    """Settings of the online hierarchy a library grows: its model, subtask discovery, schedule.

    How a forager behaves on it (novelty and instruction sharpness, its recomposition
    interval, count scope, the mixture form's weights) is its own
    :class:`mlmdp_marl.agents.ForagerConfig`; :func:`mlmdp_marl.agents.split_settings` routes
    a flat dict of settings to the two. The defaults are the weights-form settings tuned on env
    seeds 100-102 of the 20-room task (docs/RESULTS.md; two rounds): r_i = -1, c_h = 3 here,
    alpha_p = 0, kappa = 20, beta_h = 300, beta_f = 3 for the forager. The proposals of our
    first specification (r_i = -0.1, alpha_p = 1/8, kappa = 10, beta_h = 10) reach about half
    the goals; :data:`SPEC_DEFAULTS` holds them as flat settings (``split_settings``).

    Attributes:
        state_reward: r_i^0, the base interior reward per step.
        temperature: lambda at every layer.
        boundary_mass: eps_b, the passive mass of each virtual copy (E11).
        access_scale: alpha in ``P_t = alpha D / max D`` (E19).
        genesis_factors: k^l for layers 0 .. L-2; the hierarchy has ``len + 1`` layers. Empty:
            a flat library (the base layer only: no subtasks, factors or higher layers), what
            foragers that never read the hierarchy (explore, passive) need.
        mixture_basis: also solve the subtask basis Z_T of layer 0, which foragers in the
            mixture form (the paper's Eq. 2) read; the weights form does not need it.
        higher_reward: "constant" (``-higher_cost`` per higher step) or "accumulated" (E16).
        higher_cost: c_h of the constant higher-layer reward.
        frontier_optimism: kappa_opt, desirability of unseen states relative to a copy.
        refresh_interval: least steps between rebuilds of layer 0 when new states wait (T_solve).
        refresh_growth: a rebuild waits until the seen states exceed the modelled ones by this
            fraction (at least one state); seen states not yet modelled count as frontier,
            discounted by the forager's own visits.
        nmf_interval: steps between factor refinements (T_nmf) after a subtask is born; the
            interval doubles after every refinement up to ``nmf_interval_max``.
        nmf_interval_max: the longest interval between refinements.
        nmf_iterations: KL multiplicative updates per refinement (n_mu).
        nmf_threshold: the NMF target is Z_copies with every entry below this fraction of its
            column's peak dropped (the basis decays by orders of magnitude per room), so it is
            sparse with a bounded number of entries per column (:func:`copy_basis_target`).
        nmf_tolerance: on a target and factor shape unchanged since the last refinement, the
            KL updates stop once one lowers the divergence by no more than this fraction; a
            layer whose last update gained no more than that is not refined again until its
            data change (after a change every ``nmf_iterations`` update runs).
        birth_boost: factor on a new subtask's birth block in its first column of D
            (:func:`grow_factors`); 1 turns it off (duplicate subtasks then survive; on 50 rooms
            2 of 10 seeds failed with it and 4 of 10 without it, docs/RESULTS.md).
        birth_scope: which k^0 discoveries make a layer-0 subtask (docs/algorithm.md, section 7):
            "library" (every k^0 states new to the library, in discovery order, whoever found
            them, seeded on those states), "creator" (born as with "library", but seeded on the
            last k^0 states that its creator, the forager whose discovery completed the k^0,
            found: they lie together even when foragers explore far apart), "creator_block"
            (born as with "library", seeded on those of the library's last k^0 discoveries that
            the creator made), "forager" (born
            every k^0 states that one forager found, seeded on them; a forager's last partial
            block makes no subtask) or "visits" (born every k^0 states that one forager visited
            for the first time, whether or not the library knew them, seeded on them: with
            map-only members, ``SharedTaskLibrary.join(agent, map_only=True)``, a forager
            grows its own hierarchy on a map learned from everyone). With one forager (and no
            map-only member) all five are the same, bit for bit.
        subtask_partition: how the factors of the layers with subtasks are seeded.
            "communities" (the default, CHANGELOG.md; measured in docs/RESULTS.md): layer 0's
            cells are the communities of the known map under the constant Potts model
            (``partition_resolution``; rooms joined by doors, large open areas cut into
            pieces), and their number is the number of layer-0 subtasks: a subtask is born
            when the known map gains a community, not every k^0 discoveries (``birth_scope``
            then only says whose discovery it was); the layers above keep the genesis rule
            and Voronoi cells on the graph of adjacent subtasks.
            "voronoi" (the default from a4e7946 on): on a partition of the layer's known graph
            into as many connected cells as it has subtasks (farthest-point seeds,
            breadth-first Voronoi cells); the factors are re-seeded on the cells whenever the
            partition changes and refined by the KL updates from there
            (:mod:`shared_library.partition`), so the subtasks are a function of the known map
            and their number, not of who found which state first; the birth rule still says
            when a subtask is born. "medoids": the same, with the seeds then moved to their
            cells' medoids (graph k-medoids iterations) so the cells follow doors better.
            "none" (the default before): the birth rule's birth blocks at layer 0, birth
            blocks of k^l consecutive rows above; such subtasks can hold mass in distant
            places, which got lone foragers stuck on long corridors and made sharing cost on
            grids (docs/issue14.md, docs/RESULTS.md).
        partition_floor: with a ``subtask_partition``, D's entries outside a subtask's
            cell when it is seeded (1 inside), so the KL updates can move cell boundaries.
        partition_resolution: with ``subtask_partition="communities"``, the constant Potts
            model's resolution gamma: two regions of a and b states joined by e edges are
            separate cells when e < gamma a b, and an open square of side L stays whole
            when about L^3 <= 4 / gamma. 0.02 = 1 / (2 k^0) with the default k^0 = 25:
            rooms of 9 or more states joined by one door are separate, open squares up to
            side ~6 whole (:func:`shared_library.partition.community_labels`).
        higher_interval: with a ``buffer_size``, library steps between re-estimates of the
            higher layers from the buffer.
        buffer_size: transitions kept for the higher-layer estimate (docs/algorithm.md,
            section 6.5); None keeps all.
        subtask_support: "any" (a layer-0 subtask's column of D may hold mass anywhere) or
            "connected" (after every growth and refinement each column is cut to the states
            within ``SUPPORT_HOPS`` steps of the connected region, holding its peak, of the
            states where it is a main subtask, :func:`connected_support`): a subtask is one place,
            so the higher layer's dynamics (E12-E19, started from D) cannot jump between
            distant rooms that one subtask happens to span (issue 14); "local" (a new state's
            row of D from its known neighbours' rows, :func:`local_rows`, instead of every
            column's mean); "local_connected" (both); "connected_access" (D itself, the
            NMF and the memberships untouched: only the higher layer's dynamics are built from
            the connected cut of D, so a subtask's start distribution at layer 1, E19, is one
            place).
    """

    state_reward: float = -1.0
    temperature: float = 1.0
    boundary_mass: float = 0.05
    access_scale: float = 0.05
    genesis_factors: tuple[int, ...] = (25, 5)
    mixture_basis: bool = False
    higher_reward: str = "constant"
    higher_cost: float = 3.0
    frontier_optimism: float = 1.0
    refresh_interval: int = 10
    refresh_growth: float = 0.0
    nmf_interval: int = 50
    nmf_interval_max: int = 2000
    nmf_iterations: int = 20
    nmf_threshold: float = 1e-8
    nmf_tolerance: float = 1e-4
    birth_boost: float = 2.0
    birth_scope: str = "library"
    subtask_partition: str = "communities"
    partition_floor: float = 0.05
    partition_resolution: float = 0.02
    higher_interval: int = 10
    buffer_size: int | None = None
    subtask_support: str = "any"

    def __post_init__(self) -> None:
        for name in (
            "temperature",
            "boundary_mass",
            "higher_cost",
            "frontier_optimism",
            "partition_resolution",
        ):
            check_positive_number(getattr(self, name), name)
        if not 0 < self.access_scale <= 1:
            raise ValueError(f"access_scale must lie in (0, 1]; got {self.access_scale!r}")
        if not np.isfinite(self.state_reward) or self.state_reward > 0:
            raise ValueError(f"state_reward must be finite and <= 0; got {self.state_reward!r}")
        factors = tuple(self.genesis_factors)
        if any(not _is_whole(k) or k < 1 for k in factors):
            raise ValueError(f"genesis_factors must be integers >= 1; got {factors!r}")
        object.__setattr__(self, "genesis_factors", tuple(int(k) for k in factors))
        if not isinstance(self.mixture_basis, (bool, np.bool_)):
            raise ValueError(f"mixture_basis must be a bool; got {self.mixture_basis!r}")
        object.__setattr__(self, "mixture_basis", bool(self.mixture_basis))
        if self.higher_reward not in ("constant", "accumulated"):
            raise ValueError(
                f"higher_reward must be 'constant' or 'accumulated'; got {self.higher_reward!r}"
            )
        if self.birth_scope not in BIRTH_SCOPES:
            raise ValueError(
                "birth_scope must be 'library', 'creator', 'creator_block', 'forager' or "
                f"'visits'; got {self.birth_scope!r}"
            )
        if self.subtask_partition not in SUBTASK_PARTITIONS:
            raise ValueError(
                f"subtask_partition must be one of {SUBTASK_PARTITIONS}; got "
                f"{self.subtask_partition!r}"
            )
        if (
            isinstance(self.partition_floor, bool)
            or not isinstance(self.partition_floor, (int, float, np.number))
            or not 0 <= self.partition_floor <= 1
        ):
            raise ValueError(f"partition_floor must lie in [0, 1]; got {self.partition_floor!r}")
        for name in ("nmf_threshold", "nmf_tolerance"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.number))
                or not 0 <= value < 1
            ):
                raise ValueError(f"{name} must lie in [0, 1); got {value!r}")
        if (
            isinstance(self.birth_boost, bool)
            or not isinstance(self.birth_boost, (int, float, np.number))
            or not np.isfinite(self.birth_boost)
            or self.birth_boost < 1
        ):
            raise ValueError(f"birth_boost must be finite and >= 1; got {self.birth_boost!r}")
        if not np.isfinite(self.refresh_growth) or self.refresh_growth < 0:
            raise ValueError(f"refresh_growth must be finite and >= 0; got {self.refresh_growth!r}")
        for name in (
            "refresh_interval",
            "nmf_interval",
            "nmf_iterations",
            "higher_interval",
            "nmf_interval_max",
        ):
            value = getattr(self, name)
            if not _is_whole(value) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1; got {value!r}")
        if self.subtask_support not in SUBTASK_SUPPORTS:
            raise ValueError(
                f"subtask_support must be one of {SUBTASK_SUPPORTS}; got {self.subtask_support!r}"
            )
        if self.buffer_size is not None and (
            not _is_whole(self.buffer_size) or self.buffer_size < 1
        ):
            raise ValueError(
                f"buffer_size must be None or an integer >= 1; got {self.buffer_size!r}"
            )

    @property
    def n_layers(self) -> int:
        return len(self.genesis_factors) + 1

    def to_dict(self) -> dict:
        return {name: (list(v) if isinstance(v, tuple) else v) for name, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, values: dict) -> OnlineConfig:
        known = set(cls.__dataclass_fields__)
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown OnlineConfig fields: {sorted(unknown)}")
        converted = {k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items()}
        return cls(**converted)


SPEC_DEFAULTS = {
    "state_reward": -0.1,
    "passive_weight": 0.125,
    "instruction_sharpness": 10.0,
    "higher_novelty_sharpness": 10.0,
}
"""Our first, untuned proposals where the tuned defaults differ (docs/algorithm.md, section 8)."""


@dataclass(frozen=True)
class FactorPair:
    """Non-negative factors ``Z ~ D W`` of one layer: D (n_interior, n_subtasks), W (n_subtasks,
    n_interior)."""

    subtask_factor: np.ndarray
    mixing_factor: np.ndarray

    def __post_init__(self) -> None:
        for name in ("subtask_factor", "mixing_factor"):
            array = read_only(np.array(getattr(self, name), dtype=np.float64))
            object.__setattr__(self, name, array)

    @property
    def n_subtasks(self) -> int:
        return int(self.subtask_factor.shape[1])


@dataclass(frozen=True, eq=False)
class LayerModel:
    """One layer of the online hierarchy (a first-exit LMDP with virtual copies and a frontier).

    Attributes:
        layer: 0 for the base.
        interior_dynamics: row form, shape (n, n): p(j | i) among interior states (CSR at layer 0,
            dense above). Rows may sum to less than one; the rest is ``frontier_mass``.
        frontier_mass: shape (n,), passive mass into states not yet seen (optimistic exits).
        exponentiated_reward: m = exp(r / lambda), shape (n,).
        copy_basis: Z_copies, shape (n, n); column j = desirability of "reach j's copy". None at
            the base layer, which keeps only its factorisation (``lu``).
        frontier_desirability: shape (n,), desirability from the frontier exits alone with
            frontier desirability ``frontier_optimism``.
        states: the global id of each interior state (base states at layer 0, subtask ids above).
    """

    layer: int
    states: np.ndarray
    interior_dynamics: object
    frontier_mass: np.ndarray
    exponentiated_reward: np.ndarray
    copy_basis: np.ndarray
    frontier_desirability: np.ndarray
    lu: object = field(repr=False, default=None)
    boundary_mass: float = 0.05
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_interior(self) -> int:
        return int(self.states.size)

    def dense_basis(self) -> np.ndarray:
        """Z_copies as a dense read-only (n, n) array, computed once per model and shared.

        For small layers (tests, diagnostics, a forager's dense fast path): the library itself
        never calls it; its NMF uses the sparse :func:`copy_basis_target`. Entries below
        ``DENSE_FLOOR`` are stored as 0: with weights kept above exp(-300) of the forager's own
        desirability (agents.hierarchical), products above the subnormal range are what
        matters, and subnormal operands made each Z w product several times slower.
        :func:`dense_copy_basis` keeps every entry.
        """
        if "dense" not in self._cache:
            basis = dense_copy_basis(self)
            basis = np.where(basis < DENSE_FLOOR, 0.0, basis)
            self._cache["dense"] = read_only(basis)
        return self._cache["dense"]


def _layer_from_dynamics(
    layer: int,
    states: np.ndarray,
    dynamics: object,
    frontier_mass: np.ndarray,
    reward: np.ndarray,
    config: OnlineConfig,
) -> LayerModel:
    """Solve the copy basis and frontier desirability of one layer (E8, E11)."""
    n = states.size
    eps = config.boundary_mass
    m = np.exp(np.clip(reward / config.temperature, -700.0, 0.0))
    scaled = m / (1.0 + eps)
    copy_rhs = np.diag(scaled * eps) if not sp.issparse(dynamics) else None
    frontier_rhs = scaled * frontier_mass * config.frontier_optimism
    if sp.issparse(dynamics):
        dynamics = read_only_csr(sp.csr_array(dynamics))
        system = sp.csc_array(sp.eye_array(n, format="csc") - sp.diags_array(scaled) @ dynamics)
        lu = spla.splu(
            system,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        copy_basis = None  # the base layer keeps only its factorisation (see layer_desirability)
        frontier = lu.solve(frontier_rhs)
    else:
        dynamics = read_only(np.array(dynamics, dtype=np.float64))
        system = np.eye(n) - scaled[:, None] * dynamics
        lu = scipy.linalg.lu_factor(system)
        copy_basis = scipy.linalg.lu_solve(lu, copy_rhs)
        frontier = scipy.linalg.lu_solve(lu, frontier_rhs)
    return LayerModel(
        layer,
        read_only(np.asarray(states, dtype=np.int64)),
        dynamics,
        read_only(np.asarray(frontier_mass, dtype=np.float64)),
        read_only(m),
        None if copy_basis is None else read_only(np.maximum(copy_basis, 0.0)),
        read_only(np.maximum(frontier, 0.0)),
        lu,
        config.boundary_mass,
    )


def layer_desirability(model: LayerModel, copy_weights: np.ndarray) -> np.ndarray:
    """z = Z_copies w + z_frontier (E9 with the copies' weights), shape (n_interior,).

    At the base layer this is one sparse triangular solve with the stored factorisation,
    ``z = solve(I - M R / (1 + eps), M eps w / (1 + eps)) + z_frontier``; no dense basis is kept.
    """
    if model.copy_basis is not None:
        return model.copy_basis @ copy_weights + model.frontier_desirability
    eps = model.boundary_mass
    rhs = model.exponentiated_reward * (eps / (1.0 + eps)) * copy_weights
    return np.maximum(model.lu.solve(rhs), 0.0) + model.frontier_desirability


def dense_copy_basis(model: LayerModel) -> np.ndarray:
    """Z_copies as a dense (n, n) array (computed from the factorisation at the base layer)."""
    if model.copy_basis is not None:
        return model.copy_basis
    eps = model.boundary_mass
    rhs = np.diag(model.exponentiated_reward * (eps / (1.0 + eps)))
    return np.maximum(model.lu.solve(rhs), 0.0)


def build_base_layer(
    passive_dynamics: sp.csr_array, states: np.ndarray, config: OnlineConfig
) -> LayerModel:
    """Layer 0 on the seen states: known local rows, unseen neighbours as the frontier
    (docs/algorithm.md, section 6.1).

    Args:
        passive_dynamics: the environment's CSR passive dynamics over all its states.
        states: the seen base states, in the order they were first seen, shape (n,).
        config: the settings (state_reward, temperature, boundary_mass, frontier_optimism).
    """
    states = np.asarray(states, dtype=np.int64)
    rows = sp.csr_array(passive_dynamics[states])
    dynamics = sp.csr_array(rows[:, states])
    frontier = np.clip(1.0 - np.asarray(dynamics.sum(axis=1)).ravel(), 0.0, 1.0)
    reward = np.full(states.size, config.state_reward)
    return _layer_from_dynamics(0, states, dynamics, frontier, reward, config)


def access_matrix(factors: FactorPair, config: OnlineConfig) -> np.ndarray:
    """Raw subtask access ``alpha D / max D`` in row form, shape (n_interior, n_subtasks) (E19)."""
    D = factors.subtask_factor
    peak = D.max() if D.size else 0.0
    return config.access_scale * D / peak if peak > 0 else np.zeros_like(D)


def _augmented_blocks(model: LayerModel, access: np.ndarray):
    """Row-normalised [interior | frontier | subtasks] blocks of the augmented chain (E12)."""
    norm = 1.0 / (1.0 + access.sum(axis=1))
    dyn = model.interior_dynamics
    if sp.issparse(dyn):
        interior = sp.csr_array(sp.diags_array(norm) @ dyn)
    else:
        interior = norm[:, None] * np.asarray(dyn)
    return interior, norm * model.frontier_mass, norm[:, None] * access


def _solve_augmented(interior, rhs: np.ndarray) -> np.ndarray:
    n = rhs.shape[0]
    if sp.issparse(interior):
        system = sp.csc_array(sp.eye_array(n, format="csc") - interior)
        return spla.splu(
            system,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        ).solve(rhs)
    return np.linalg.solve(np.eye(n) - interior, rhs)


def build_higher_layer(
    model: LayerModel,
    factors: FactorPair,
    config: OnlineConfig,
    *,
    subtask_ids: np.ndarray,
    buffer_states: np.ndarray | None = None,
) -> LayerModel:
    """Layer l + 1 from layer l (E12-E16), with the frontier as the real boundary.

    ``X = solve(I - Rtil_II, [Rtil_IT | Rtil_IF])``; row t of the higher layer is the first-exit
    distribution into subtasks and frontier from the start distribution ``Rtil_IT[:, t]``.

    Args:
        model: layer l.
        factors: layer l's NMF factors (their D gives the access, E19).
        config: settings (access_scale, higher_reward, higher_cost).
        subtask_ids: global ids of the layer's subtasks, shape (n_subtasks,).
        buffer_states: local indices of layer-l states in the experience buffer
            (docs/algorithm.md, section 6.5); the estimate is restricted to them (mass leaving
            them is lost, then rows renormalised). None uses every state, which is the offline
            construction exactly.
    """
    if config.subtask_support == "connected_access" and model.layer == 0:
        access = access_matrix(connected_support(factors, model), config)
    else:
        access = access_matrix(factors, config)
    interior, frontier, into_subtasks = _augmented_blocks(model, access)
    keep = None if buffer_states is None else np.unique(np.asarray(buffer_states, dtype=np.int64))
    if keep is not None:
        interior = (
            interior[keep][:, keep] if sp.issparse(interior) else interior[np.ix_(keep, keep)]
        )
        frontier = frontier[keep]
        into_subtasks = into_subtasks[keep]
        m_keep = model.exponentiated_reward[keep]
    else:
        m_keep = model.exponentiated_reward
    rhs = np.column_stack([into_subtasks, frontier])
    exits = _solve_augmented(interior, rhs)
    start = into_subtasks  # start mass of subtask t at state s
    start_mass = start.sum(axis=0)
    flows = start.T @ exits  # (n_subtasks, n_subtasks + 1)
    total = flows.sum(axis=1)
    ok = (start_mass > 0) & (total > 0)
    flows[ok] /= total[ok, None]
    flows[~ok] = 0.0
    flows[~ok, :-1] = 1.0 / flows.shape[0]  # no estimate yet: uniform (the paper's section 3.1)
    if config.higher_reward == "constant":
        reward = np.full(flows.shape[0], -config.higher_cost)
    else:
        log_m = np.log(np.maximum(m_keep, _FLOOR)) * config.temperature
        visits = _solve_augmented(interior, log_m)  # accumulated reward from each state
        reward = np.where(start_mass > 0, start.T @ visits / np.maximum(start_mass, _FLOOR), 0.0)
        reward = np.clip(reward, -50.0, 0.0)
    return _layer_from_dynamics(
        model.layer + 1, subtask_ids, flows[:, :-1], flows[:, -1], reward, config
    )


def subtask_basis(model: LayerModel, factors: FactorPair, config: OnlineConfig) -> np.ndarray:
    """Z_T: desirability of "reach subtask t" at every interior state, shape (n, n_subtasks).

    Solved on the augmented chain (E12) with Q_t = I and frontier desirability 0.
    """
    access = access_matrix(factors, config)
    interior, _, into_subtasks = _augmented_blocks(model, access)
    m = model.exponentiated_reward
    if sp.issparse(interior):
        weighted = sp.csr_array(sp.diags_array(m) @ interior)
    else:
        weighted = m[:, None] * interior
    return np.maximum(_solve_augmented(weighted, m[:, None] * into_subtasks), 0.0)


DENSE_FLOOR = 1e-170
"""Entries of the cached dense copy basis below this are 0 (:meth:`LayerModel.dense_basis`)."""

BIRTH_BOOST = 2.0
"""Default factor on a new subtask's birth block (:func:`grow_factors`, ``birth_boost``)."""


SUBTASK_SUPPORTS = ("any", "connected", "local", "local_connected", "connected_access")
"""The values of ``OnlineConfig.subtask_support``."""
SUPPORT_LEVEL = 0.5
"""A state is in a subtask's region when its D entry is >= this fraction of the state's largest
entry (the subtask is one of its main ones; ``connected_support``)."""
SUPPORT_HOPS = 3
"""Steps of the layer's graph kept around that region (the subtask's soft edge)."""


def connected_support(
    factors: FactorPair,
    model: LayerModel,
    *,
    level: float = SUPPORT_LEVEL,
    hops: int = SUPPORT_HOPS,
) -> FactorPair:
    """Each column of D cut to one place: the connected region (in the layer's interior
    graph) of the states where it is a main subtask (D entry >= ``level`` x the row's largest)
    that holds its largest entry among them, widened by
    ``hops`` steps; every entry outside is set to 0. A row that would be all 0 takes the
    subtasks whose places are nearest to it (one more step at a time); a row no place reaches
    keeps its entries. W is unchanged. The multiplicative updates keep zeros zero, so a cut stays
    cut until new rows (the per-column mean) are added, which the next call cuts again.
    """
    D = np.array(factors.subtask_factor, dtype=np.float64)
    n, k = D.shape
    if k == 0 or n == 0:
        return factors
    from scipy.sparse.csgraph import connected_components

    graph = sp.csr_array(model.interior_dynamics)
    graph = sp.csr_array(((graph + graph.T) > 0).astype(np.float64))
    step = sp.csr_array(graph + sp.eye_array(n, format="csr"))
    row_peak = D.max(axis=1, keepdims=True)
    strong = (D >= level * row_peak) & (row_peak > 0)
    keep = np.zeros((n, k), dtype=bool)
    for j in range(k):
        rows = np.flatnonzero(strong[:, j])
        if rows.size == 0:
            continue
        peak = int(np.argmax(D[rows, j]))  # its largest entry where it is a main subtask
        _, labels = connected_components(graph[rows][:, rows], directed=False)
        own = labels[peak]
        keep[rows[labels == own], j] = True
    region = keep.astype(np.float64)
    for _ in range(hops):  # its soft edge
        region = step @ region
    keep = region > 0
    cut = np.where(keep, D, 0.0)
    empty = ~np.any(cut > 0, axis=1)
    while np.any(empty):  # a state in no subtask's place joins the places nearest to it
        region = step @ region
        grown = (region > 0) & empty[:, None]
        if not np.any(grown & (D > 0)):
            break
        cut = np.where(grown, D, cut)
        empty = ~np.any(cut > 0, axis=1)
    cut[empty] = D[empty]
    return FactorPair(cut, factors.mixing_factor)


def local_rows(
    factors: FactorPair, old_states: int, old_subtasks: int, model: LayerModel
) -> FactorPair:
    """New state rows of D (rows ``old_states`` on) from their neighbours, not the column means.

    The mean rule (:func:`grow_factors`) puts a newly seen state into every subtask at its
    average level, also subtasks far away; the multiplicative updates keep what they are
    given, so a subtask can keep a lobe in a distant room for good (issue 14: one subtask in
    rooms 0, 1 and 26 of 50). Here a new row's entries in the old subtasks are the mean of its
    already-known neighbours' rows in the layer's interior graph (new states reached only
    through other new states in the order they are reached); a new row no known state reaches
    keeps the mean rule. Entries in new subtask columns (their birth seeding) are unchanged.
    """
    D = np.array(factors.subtask_factor, dtype=np.float64)
    n = D.shape[0]
    if old_states >= n or old_subtasks == 0:
        return factors
    graph = sp.csr_array(model.interior_dynamics)
    graph = sp.csr_array(((graph + graph.T) > 0).astype(np.float64))
    indptr, indices = graph.indptr, graph.indices
    known = np.zeros(n, dtype=bool)
    known[:old_states] = True
    pending = list(range(old_states, n))
    while pending:
        left = []
        filled = []
        for r in pending:
            nbrs = indices[indptr[r] : indptr[r + 1]]
            nbrs = nbrs[known[nbrs] & (nbrs != r)]
            if nbrs.size:
                D[r, :old_subtasks] = D[nbrs, :old_subtasks].mean(axis=0)
                filled.append(r)
            else:
                left.append(r)
        if not filled:
            break
        known[filled] = True
        pending = left
    return FactorPair(D, factors.mixing_factor)


def grow_factors(
    factors: FactorPair | None,
    n_states: int,
    n_subtasks: int,
    *,
    birth_block: int | None = None,
    boost: float = BIRTH_BOOST,
    birth_rows: Sequence[np.ndarray] | None = None,
) -> FactorPair:
    """Extend factors to ``n_states`` rows and ``n_subtasks`` columns (the paper's section 3.1;
    docs/algorithm.md, section 6.3).

    New state rows of D are the per-column mean (new columns of W the per-row mean); a new
    subtask column of D is the mean of D's columns and a new row of W the mean of W's rows; the
    very first factors are all ones ("small uniform default values").

    ``birth_block`` (k^l of the layer; None: off): subtask j is born when the layer reaches
    (j + 1) k^l states, so rows [j k^l, (j + 1) k^l) (states in discovery order) are the ones
    whose discovery created it; its new column is multiplied by ``boost`` there. Without
    this, subtasks born from identical columns stay identical: the multiplicative updates (E21)
    keep equal columns equal, and with the mean rule every subtask born while all others are
    equal (the first ones, or several born between two refinements) is a duplicate (3 of 20 on
    the 20-room task).

    ``birth_rows`` (instead of ``birth_block``): ``birth_rows[j]`` holds the rows of subtask j's
    birth block, for every subtask ``j < n_subtasks`` (rows outside ``[0, n_states)`` are
    skipped); used when the discoveries that make a subtask are not consecutive rows.
    """
    if birth_rows is not None and birth_block is not None:
        raise ValueError("give birth_block or birth_rows, not both")
    if birth_rows is not None and len(birth_rows) < n_subtasks:
        raise ValueError(
            f"birth_rows must hold a block for each of the {n_subtasks} subtasks; got "
            f"{len(birth_rows)}"
        )
    first = factors is None or factors.n_subtasks == 0
    if first:
        if n_subtasks == 0:
            return FactorPair(np.zeros((n_states, 0)), np.zeros((0, n_states)))
        D, W = np.ones((n_states, n_subtasks)), np.ones((n_subtasks, n_states))
        old_subtasks = 0
    else:
        D, W = factors.subtask_factor, factors.mixing_factor
        old_states, old_subtasks = D.shape
        if n_states < old_states or n_subtasks < old_subtasks:
            raise ValueError("factors only grow")
        D = np.vstack([D, np.tile(D.mean(axis=0), (n_states - old_states, 1))])
        W = np.hstack([W, np.tile(W.mean(axis=1, keepdims=True), (1, n_states - old_states))])
        if n_subtasks > old_subtasks:
            extra = n_subtasks - old_subtasks
            D = np.hstack([D, np.tile(D.mean(axis=1, keepdims=True), (1, extra))])
            W = np.vstack([W, np.tile(W.mean(axis=0), (extra, 1))])
    if birth_block is not None and n_subtasks > old_subtasks:
        if (
            isinstance(birth_block, bool)
            or not isinstance(birth_block, (int, np.integer))
            or birth_block < 1
        ):
            raise ValueError(f"birth_block must be an integer >= 1 or None; got {birth_block!r}")
        for j in range(old_subtasks, n_subtasks):
            D[j * birth_block : (j + 1) * birth_block, j] *= boost
    if birth_rows is not None:
        for j in range(old_subtasks, n_subtasks):
            rows = np.asarray(birth_rows[j], dtype=np.int64)
            D[rows[(rows >= 0) & (rows < n_states)], j] *= boost
    return FactorPair(D, W)


@dataclass(frozen=True, eq=False)
class CopyTarget:
    """A sparse non-negative NMF target ``Z`` (n, m), stored for fast KL updates.

    Rows and columns are stored permuted by ``row_order`` / ``col_order`` (a bandwidth-reducing
    order for square targets), so that every block of ``_ROW_BLOCK`` consecutive stored rows
    touches a narrow range of stored columns: the product ``D W`` at the stored entries is then a
    few small dense products (``blocks``), O(n k span) flops and O(nnz) gathers, never (n, m).

    Attributes:
        shape: (n, m) of the target.
        row_order, col_order: stored row r is target row ``row_order[r]`` (columns alike).
        indptr, indices, data: the permuted target in CSR form (sorted indices, data > 0).
        blocks: per row block ``(r0, r1, lo, hi, c0, c1, flat)``: stored rows r0..r1-1 hold
            entries lo..hi-1, all in stored columns c0..c1-1; ``flat`` indexes them in the
            (r1 - r0, c1 - c0) dense block.
        digest: SHA-256 of the target (shape, order, CSR arrays), to tell whether it changed.
    """

    shape: tuple[int, int]
    row_order: np.ndarray
    col_order: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    blocks: tuple
    digest: str

    @property
    def nnz(self) -> int:
        return int(self.data.size)

    def to_csr(self) -> sp.csr_array:
        """The target in its own row and column order (for tests and diagnostics)."""
        stored = sp.csr_array((self.data, self.indices, self.indptr), shape=self.shape)
        rows = np.empty_like(self.row_order)
        rows[self.row_order] = np.arange(rows.size)
        cols = np.empty_like(self.col_order)
        cols[self.col_order] = np.arange(cols.size)
        out = sp.csr_array(stored[rows][:, cols])
        out.sort_indices()
        return out

    def nbytes(self) -> int:
        arrays = [self.row_order, self.col_order, self.indptr, self.indices, self.data]
        arrays += [block[-1] for block in self.blocks]
        return int(sum(a.nbytes for a in arrays))


def make_target(target: object, threshold: float = 0.0) -> CopyTarget:
    """A :class:`CopyTarget` from a dense array or sparse matrix (entries <= 0 dropped).

    With ``threshold`` > 0, entries below ``threshold`` times their column's peak are dropped too.
    """
    if isinstance(target, CopyTarget):
        return target
    if sp.issparse(target):
        csc = sp.csc_array(target, dtype=np.float64)
        csc.sum_duplicates()
        csc.sort_indices()
        n, m = csc.shape
        data = np.maximum(csc.data, 0.0)
        cols = np.repeat(np.arange(m), np.diff(csc.indptr))
        peak = np.zeros(m)
        np.maximum.at(peak, cols, data)
        keep = (data > 0) & (data >= threshold * peak[cols])
        kept = sp.csc_array((data[keep], (csc.indices[keep], cols[keep])), shape=(n, m))
        return _target_from_csc(kept)
    Z = np.asarray(target, dtype=np.float64)
    if Z.ndim != 2:
        raise ValueError(f"target must be 2-D; got shape {Z.shape}")
    return _target_from_csc(_thresholded_columns(Z, threshold))


def _thresholded_columns(block: np.ndarray, threshold: float) -> sp.csc_array:
    """CSC of ``max(block, 0)`` keeping entries > 0 and >= threshold x their column's peak."""
    block = np.maximum(block, 0.0)
    peak = block.max(axis=0) if block.shape[0] else np.zeros(block.shape[1])
    keep = (block > 0) & (block >= threshold * peak)
    cols, rows = np.nonzero(keep.T)
    indptr = np.zeros(block.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=block.shape[1]), out=indptr[1:])
    return sp.csc_array((block[rows, cols], rows, indptr), shape=block.shape)


def copy_basis_target(model: LayerModel, threshold: float) -> CopyTarget:
    """Z_copies of ``model`` with entries below ``threshold`` x their column's peak dropped.

    Never forms the dense (n, n) basis: at the base layer each column ``Z[:, j] = M^-1 e_j
    m_j eps / (1 + eps)`` (E8) is solved from the stored sparse LU factors of ``M`` by one
    compiled triangular solve and thresholded at once (:func:`_copy_columns`), so memory is
    O(nnz) plus two (n,) vectors. Cached on the model (a model never changes).
    """
    key = ("target", float(threshold))
    if key not in model._cache:
        if model.copy_basis is not None:
            model._cache[key] = make_target(model.copy_basis, threshold)
            return model._cache[key]
        eps = model.boundary_mass
        scale = model.exponentiated_reward * (eps / (1.0 + eps))
        lu = model.lu
        lower, upper = sp.csc_array(lu.L), sp.csc_array(lu.U)
        lower.sort_indices()
        upper.sort_indices()
        indptr, indices, data = _copy_columns(
            lower.indptr.astype(np.int64),
            lower.indices.astype(np.int64),
            lower.data,
            upper.indptr.astype(np.int64),
            upper.indices.astype(np.int64),
            upper.data,
            np.asarray(lu.perm_r, dtype=np.int64),
            np.asarray(lu.perm_c, dtype=np.int64),
            np.ascontiguousarray(scale, dtype=np.float64),
            float(threshold),
        )
        n = model.n_interior
        csc = sp.csc_array((data, indices, indptr), shape=(n, n))
        model._cache[key] = _target_from_csc(csc)
    return model._cache[key]


@njit(cache=True)
def _copy_columns(
    lower_indptr: np.ndarray,
    lower_indices: np.ndarray,
    lower_data: np.ndarray,
    upper_indptr: np.ndarray,
    upper_indices: np.ndarray,
    upper_data: np.ndarray,
    perm_r: np.ndarray,
    perm_c: np.ndarray,
    scale: np.ndarray,
    threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The columns ``x_j = M^-1 e_j scale_j`` of a sparse LU (``Pr M Pc = L U``, SuperLU's
    factors: L unit lower, U upper, both CSC with sorted rows; ``Pr e_k = e_{perm_r[k]}``,
    ``(Pc y)[k] = y[perm_c[k]]``), each kept where > 0 and >= ``threshold`` x its peak.

    Returns the CSC arrays (indptr (n + 1,), row indices, values) of the kept entries, rows
    ascending within each column. The forward solve starts at the one nonzero of ``Pr e_j``.
    """
    n = scale.size
    work = np.zeros(n)
    column = np.zeros(n)
    indptr = np.zeros(n + 1, dtype=np.int64)
    capacity = max(16, 8 * n)
    indices = np.empty(capacity, dtype=np.int64)
    data = np.empty(capacity)
    nnz = 0
    for j in range(n):
        start = perm_r[j]
        work[:] = 0.0
        work[start] = scale[j]
        for c in range(start, n):  # L y = Pr e_j scale_j (unit diagonal)
            value = work[c]
            if value != 0.0:
                for e in range(lower_indptr[c], lower_indptr[c + 1]):
                    row = lower_indices[e]
                    if row > c:
                        work[row] -= lower_data[e] * value
        for c in range(n - 1, -1, -1):  # U x = y
            value = work[c]
            if value != 0.0:
                first, last = upper_indptr[c], upper_indptr[c + 1]
                value /= upper_data[last - 1]  # the diagonal: the last row of a sorted column
                work[c] = value
                for e in range(first, last - 1):
                    work[upper_indices[e]] -= upper_data[e] * value
        peak = 0.0
        for k in range(n):  # x = Pc y
            value = work[perm_c[k]]
            column[k] = value
            if value > peak:
                peak = value
        floor = threshold * peak
        for k in range(n):
            value = column[k]
            if value > 0.0 and value >= floor:
                if nnz == capacity:
                    capacity *= 2
                    grown = np.empty(capacity, dtype=np.int64)
                    grown[:nnz] = indices[:nnz]
                    indices = grown
                    more = np.empty(capacity)
                    more[:nnz] = data[:nnz]
                    data = more
                indices[nnz] = k
                data[nnz] = value
                nnz += 1
        indptr[j + 1] = nnz
    return indptr, indices[:nnz].copy(), data[:nnz].copy()


def _target_from_csc(csc: sp.csc_array) -> CopyTarget:
    n, m = csc.shape
    csr = sp.csr_array(csc)
    csr.sort_indices()
    if n == m and n > 0:
        pattern = sp.csr_array((np.ones(csr.nnz), csr.indices, csr.indptr), shape=(n, n))
        order = reverse_cuthill_mckee(sp.csr_matrix(pattern + pattern.T), symmetric_mode=True)
        order = np.asarray(order, dtype=np.int64)
        row_order = col_order = order
        inverse = np.empty(n, dtype=np.int64)
        inverse[order] = np.arange(n)
        csr = sp.csr_array(csr[order][:, order])
        csr.sort_indices()
    else:
        row_order = np.arange(n, dtype=np.int64)
        col_order = np.arange(m, dtype=np.int64)
    indptr = csr.indptr.astype(np.int64)
    indices = csr.indices.astype(np.int64)
    data = np.ascontiguousarray(csr.data, dtype=np.float64)
    blocks = []
    r0 = 0
    while r0 < n:
        r1, c0, c1 = r0, m, 0
        while r1 < n and r1 - r0 < _ROW_BLOCK:
            lo, hi = indptr[r1], indptr[r1 + 1]
            new_c0 = min(c0, int(indices[lo])) if hi > lo else c0
            new_c1 = max(c1, int(indices[hi - 1]) + 1) if hi > lo else c1
            if r1 > r0 and (r1 + 1 - r0) * max(new_c1 - new_c0, 0) > _BLOCK_ENTRIES:
                break
            r1, c0, c1 = r1 + 1, new_c0, new_c1
        lo, hi = int(indptr[r0]), int(indptr[r1])
        if hi > lo:
            local_rows = np.repeat(np.arange(r1 - r0), np.diff(indptr[r0 : r1 + 1]))
            flat = local_rows * (c1 - c0) + (indices[lo:hi] - c0)
            blocks.append((r0, r1, lo, hi, c0, c1, read_only(flat)))
        r0 = r1
    digest = hashlib.sha256()
    digest.update(np.array([n, m], dtype=np.int64).tobytes())
    for part in (row_order, col_order, indptr, indices, data):
        digest.update(part.tobytes())
    return CopyTarget(
        (n, m),
        read_only(row_order),
        read_only(col_order),
        read_only(indptr),
        read_only(indices),
        read_only(data),
        tuple(blocks),
        digest.hexdigest(),
    )


def _sampled_product(D: np.ndarray, W: np.ndarray, target: CopyTarget, out: np.ndarray) -> None:
    """``out[e] = max((D W)[i_e, j_e], floor)`` at the stored entries, block by block."""
    for r0, r1, lo, hi, c0, c1, flat in target.blocks:
        np.take(D[r0:r1] @ W[:, c0:c1], flat, out=out[lo:hi])
    np.maximum(out, _FLOOR, out=out)


def refine_factors(
    target: object,
    factors: FactorPair,
    n_iterations: int,
    *,
    tolerance: float = 0.0,
    history: list | None = None,
) -> FactorPair:
    """Warm-started Lee-Seung KL multiplicative updates (E21), ``target ~ D W``.

    The updates are exact KL-MU on the (sparse) target: an entry with ``Z_ij = 0`` contributes
    nothing to ``D^T (Z / DW)`` or ``(Z / DW) W^T``, so ``D W`` is only needed at the stored
    entries. Cost O(nnz k) gathers per update, memory O((n + m) k + nnz) plus one bounded block.

    Args:
        target: Z of shape (n, m), non-negative: a :class:`CopyTarget` (see
            :func:`copy_basis_target`), a dense array or a sparse matrix (all entries > 0 kept).
        factors: starting D (n, k) and W (k, m).
        n_iterations: most updates of W then D.
        tolerance: stop early once an update lowers the KL divergence by no more than this
            fraction of it (0 runs every update).
        history: if given, the KL divergence before each update and after the last is appended.
    """
    D = np.array(factors.subtask_factor, dtype=np.float64)
    W = np.array(factors.mixing_factor, dtype=np.float64)
    if D.shape[1] == 0:
        return FactorPair(D, W)
    target = make_target(target)
    if D.shape[0] != target.shape[0] or W.shape[1] != target.shape[1]:
        raise ValueError(f"factors {D.shape} x {W.shape} do not fit the target {target.shape}")
    D = D[target.row_order]
    W = np.ascontiguousarray(W[:, target.col_order])
    z = target.data
    positive = z > 0
    z_log_z = float(np.dot(z[positive], np.log(z[positive])))
    z_sum = float(z.sum())
    ratio = sp.csr_array((np.empty_like(z), target.indices, target.indptr), shape=target.shape)
    ratio_t = ratio.T  # shares ratio.data
    buffer = ratio.data
    previous = None
    track = history is not None or tolerance > 0
    for iteration in range(n_iterations + 1):
        if iteration == n_iterations and not track:
            break
        _sampled_product(D, W, target, buffer)
        if track:
            kl = z_log_z - float(np.dot(z, np.log(buffer))) - z_sum + float(D.sum(0) @ W.sum(1))
            if history is not None:
                history.append(kl)
            if tolerance > 0 and previous is not None and previous - kl <= tolerance * abs(kl):
                break
            previous = kl
        if iteration == n_iterations:
            break
        np.divide(z, buffer, out=buffer)
        step = (ratio_t @ D).T
        step /= np.maximum(D.sum(axis=0)[:, None], _FLOOR)
        W *= step
        _sampled_product(D, W, target, buffer)
        np.divide(z, buffer, out=buffer)
        step = ratio @ W.T
        step /= np.maximum(W.sum(axis=1)[None, :], _FLOOR)
        D *= step
    D_out = np.empty_like(D)
    D_out[target.row_order] = D
    W_out = np.empty_like(W)
    W_out[:, target.col_order] = W
    return FactorPair(D_out, W_out)
