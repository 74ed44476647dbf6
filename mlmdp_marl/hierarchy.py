"""The offline hierarchy of multitask LMDPs (Saxe et al. 2017; E12-E16).

Row form (``P[s, s_next]``, rows sum to one; the column forms of Saxe et al. transposed):

    (E12)  Rtil = row_normalise([R_II, R_IB, R_IT])       R_IT = access matrix (row s: mass into t)
    (E8)   Z = solve(I - M_I Rtil_II, M_I [Rtil_IB, Rtil_IT])   Q_aug = I: one task per exit
    (E13)  R^{l+1}_TT = Rtil_IT^T F Rtil_IT               F = inv(I - Rtil_II), never formed
    (E14)  R^{l+1}_TB = Rtil_IT^T F Rtil_IB
    (E15)  row-normalise [R^{l+1}_TT, R^{l+1}_TB] jointly
    (E16)  r^{l+1}(t) = (Rtil_IT^T F r_I)[t] / Rtil_IT[:, t].sum(),   clipped to [-50, 0]

``V = Rtil_IT^T F`` (expected visits to each interior state, per unit of start mass) is one sparse
LU of ``I - Rtil_II`` and a transposed solve with one right-hand side per subtask. The full-basis
copies (E11) that NMF factors are virtual: they are never exits of the chain used here
(docs/algorithm.md, section 3; docs/matlab_comparison.md).

A layer's augmented LMDP numbers its states as the layer's own states followed by one state per
subtask (``subtask_states``). Layer l+1's LMDP has the subtasks of layer l as interior states
``0 .. k-1`` followed by the real boundary states of layer l, in order; every layer shares the
real boundary and its rewards.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.special import logsumexp

from mlmdp_marl._validation import as_nonnegative_array
from mlmdp_marl.lmdp import LMDP, row_normalise
from mlmdp_marl.multitask import TaskBasis, solve_task_basis
from mlmdp_marl.nmf import (
    NMFOptions,
    SubtaskFactors,
    _check_alpha,
    discover_subtasks,
    full_basis_block,
    subtask_access,
)
from mlmdp_marl.readonly import read_only
from mlmdp_marl.solve import policy_row

__all__ = [
    "FirstExitFlows",
    "HIGHER_REWARD_CLIP",
    "Hierarchy",
    "HierarchyLayer",
    "augment_layer",
    "build_hierarchy",
    "first_exit_flows",
    "higher_layer_lmdp",
    "membership_access",
]

HIGHER_REWARD_CLIP = (-50.0, 0.0)
_HIGHER_REWARDS = ("expected", "constant")


def _passive_lu(matrix: sp.csr_array) -> object:
    system = sp.csc_array(sp.eye_array(matrix.shape[0], format="csc") - matrix)
    return spla.splu(
        system, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )


@dataclass(frozen=True, eq=False)
class HierarchyLayer:
    """One layer: its LMDP, the subtask states added to it (E12) and their task basis (E8).

    Attributes:
        layer: 0 for the base layer.
        lmdp: this layer's LMDP (layer 0: the problem; above: built by :func:`higher_layer_lmdp`).
        access_matrix: raw subtask access, shape (n_interior, n_subtasks); row s holds the
            passive mass from the s-th interior state into each subtask before E12's
            normalisation. Shape (n_interior, 0) at the top layer.
        augmented_lmdp: the augmented LMDP (E12) over ``lmdp``'s states then the subtask states.
        basis: Q_aug = I task basis of ``augmented_lmdp`` (E8); columns are the real boundary
            states (in ``lmdp.boundary_states`` order), then the subtasks.
        subtask_states: indices of the subtask states in ``augmented_lmdp``, shape (n_subtasks,).
        subtask_factors: the NMF factors the access came from, or None (given access, top layer).
    """

    layer: int
    lmdp: LMDP
    access_matrix: np.ndarray
    augmented_lmdp: LMDP
    basis: TaskBasis
    subtask_states: np.ndarray
    subtask_factors: SubtaskFactors | None = None

    @property
    def n_subtasks(self) -> int:
        return int(self.subtask_states.size)

    @property
    def default_boundary_reward(self) -> np.ndarray:
        """The real boundary rewards of ``lmdp``, shape (n_boundary,)."""
        return self.lmdp.state_reward[self.lmdp.boundary_states]

    def task_log_weights(
        self, boundary_reward: object | None = None, subtask_reward: object | None = None
    ) -> np.ndarray:
        """log w = [r_b, r_t] / lambda over the basis columns (E9-E10 with Q_aug = I).

        Args:
            boundary_reward: r_b over the real boundary, shape (n_boundary,); ``-inf`` allowed;
                default the LMDP's own boundary rewards.
            subtask_reward: r_t over the subtasks, shape (n_subtasks,), finite or ``-inf``;
                default 0 (desirability 1: "reach any subtask").

        Returns:
            log task weights of shape (n_boundary + n_subtasks,).
        """
        n_b = self.lmdp.n_boundary
        rb = self.default_boundary_reward if boundary_reward is None else boundary_reward
        rb = np.asarray(rb, dtype=np.float64)
        if rb.shape != (n_b,):
            raise ValueError(f"boundary_reward must have shape ({n_b},); got {rb.shape}")
        rt = np.zeros(self.n_subtasks) if subtask_reward is None else subtask_reward
        rt = np.asarray(rt, dtype=np.float64)
        if rt.shape != (self.n_subtasks,):
            raise ValueError(f"subtask_reward must have shape ({self.n_subtasks},); got {rt.shape}")
        log_w = np.concatenate([rb, rt]) / self.lmdp.temperature
        if np.any(np.isnan(log_w)) or np.any(log_w == np.inf):
            raise ValueError("boundary_reward and subtask_reward must not hold NaN or +inf")
        return log_w

    def log_desirability(
        self,
        boundary_reward: object | None = None,
        subtask_reward: object | None = None,
        states: np.ndarray | None = None,
    ) -> np.ndarray:
        """log z = logsumexp_j(log Z[s, j] + log w_j) (E9 in log space) at ``states``.

        ``states`` index ``augmented_lmdp`` (default all of its states).
        """
        log_w = self.task_log_weights(boundary_reward, subtask_reward)
        log_Z = self.basis.log_desirability_basis
        rows = log_Z if states is None else log_Z[np.asarray(states)]
        return logsumexp(rows + log_w[None, :], axis=1)

    def next_state_distribution(
        self,
        state: int,
        boundary_reward: object | None = None,
        subtask_reward: object | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The optimal next-state distribution a*(.|state) for a task (E3 on the E12 row).

        Args:
            state: a state of ``lmdp`` (index into ``augmented_lmdp`` too).
            boundary_reward: the task's real boundary rewards, as in :meth:`task_log_weights`.
            subtask_reward: the task's subtask rewards, as in :meth:`task_log_weights`.

        Returns:
            (next_states, probabilities): next_states index ``augmented_lmdp``, so subtask t is
            ``subtask_states[t]``; probabilities sum to one. A boundary state returns itself.
        """
        P = self.augmented_lmdp.passive_dynamics
        n = self.lmdp.n_states
        if isinstance(state, bool) or not isinstance(state, (int, np.integer)):
            raise TypeError(f"state must be an integer; got {type(state).__name__}")
        if not 0 <= state < n:
            raise ValueError(f"state must lie in [0, {n}); got {state}")
        start, stop = P.indptr[state], P.indptr[state + 1]
        support = P.indices[start:stop]
        if np.isin(state, self.lmdp.boundary_states) or support.size == 0:
            return np.array([state]), np.array([1.0])
        log_z = self.log_desirability(boundary_reward, subtask_reward, support)
        probabilities = policy_row(np.arange(support.size), P.data[start:stop], log_z)
        return np.array(support), probabilities

    def __repr__(self) -> str:
        return (
            f"HierarchyLayer(layer={self.layer}, n_states={self.lmdp.n_states}, "
            f"n_subtasks={self.n_subtasks})"
        )


@dataclass(frozen=True, eq=False)
class Hierarchy:
    """A stack of layers, base first (layer l+1's interior states are layer l's subtasks)."""

    layers: tuple[HierarchyLayer, ...]

    @property
    def n_layers(self) -> int:
        return len(self.layers)

    def next_state_distribution(
        self,
        layer: int,
        state: int,
        boundary_reward: object | None = None,
        subtask_reward: object | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """a*(.|state) at ``layer`` for a task (see HierarchyLayer.next_state_distribution)."""
        if not 0 <= layer < self.n_layers:
            raise ValueError(f"layer must lie in [0, {self.n_layers}); got {layer}")
        return self.layers[layer].next_state_distribution(state, boundary_reward, subtask_reward)

    def __repr__(self) -> str:
        parts = ", ".join(
            f"(n_states={layer.lmdp.n_states}, n_subtasks={layer.n_subtasks})"
            for layer in self.layers
        )
        return f"Hierarchy(layers=[{parts}])"


def _check_access(lmdp: LMDP, access_matrix: object) -> np.ndarray:
    if isinstance(access_matrix, (sp.sparray, sp.spmatrix)):
        access_matrix = access_matrix.toarray()
    access = as_nonnegative_array(access_matrix, "access_matrix")
    if access.ndim != 2 or access.shape[0] != lmdp.n_interior:
        raise ValueError(
            f"access_matrix must have shape (n_interior={lmdp.n_interior}, n_subtasks); "
            f"got {access.shape}"
        )
    if access.shape[1] > lmdp.n_states:
        raise ValueError(
            f"access_matrix must have at most n_states={lmdp.n_states} columns; "
            f"got {access.shape[1]}"
        )
    empty = np.flatnonzero(access.sum(axis=0) <= 0)
    if empty.size:
        raise ValueError(
            f"access_matrix column {empty[0]} is all zero: every subtask needs access mass"
        )
    return access


def augment_layer(
    lmdp: LMDP,
    access_matrix: object | None,
    *,
    layer: int = 0,
    subtask_factors: SubtaskFactors | None = None,
) -> HierarchyLayer:
    """Add subtask states to an LMDP (E12) and solve their basis (E8, Q_aug = I).

    Args:
        lmdp: the layer's LMDP.
        access_matrix: raw access of shape (n_interior, n_subtasks), non-negative and finite,
            every column with positive mass; None for a layer without subtasks (the top).
        layer: the layer index recorded in the result.
        subtask_factors: recorded in the result when the access came from NMF.

    Returns:
        HierarchyLayer. Interior rows of the augmented LMDP are ``[p(.|s), access[s]]`` divided
        by ``1 + access[s].sum()``; subtask states are absorbing with reward 0.

    Raises:
        ValueError: wrong shape, negative, non-finite or all-zero columns of ``access_matrix``.
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    n, interior = lmdp.n_states, lmdp.interior_states
    if access_matrix is None:
        access = np.zeros((lmdp.n_interior, 0))
    else:
        access = _check_access(lmdp, access_matrix)
    k = access.shape[1]
    subtasks = n + np.arange(k)
    if k == 0:
        augmented = lmdp
    else:
        extra = np.zeros((n, k))
        extra[interior] = access
        rows = sp.hstack([lmdp.passive_dynamics, sp.csr_array(extra)], format="csr")
        scale = np.ones(n)
        scale[interior] = 1.0 / (1.0 + access.sum(axis=1))
        body = sp.csr_array(sp.diags_array(scale) @ rows)
        body.resize((n + k, n + k))
        reward = np.concatenate([lmdp.state_reward, np.zeros(k)])
        augmented = LMDP(
            body, reward, np.concatenate([lmdp.boundary_states, subtasks]), lmdp.temperature
        )
    basis = solve_task_basis(augmented)
    return HierarchyLayer(
        layer, lmdp, read_only(access), augmented, basis, read_only(subtasks), subtask_factors
    )


@dataclass(frozen=True, eq=False)
class FirstExitFlows:
    """Unnormalised first-exit flows of a layer's augmented passive chain (E13, E14, E16).

    Starting from start mass ``Rtil_IT[:, t]`` and running the augmented passive chain until it
    first enters a subtask or a real boundary state:

    Attributes:
        subtask_to_subtask: (n_subtasks, n_subtasks), R^{l+1}_TT before E15.
        subtask_to_boundary: (n_subtasks, n_boundary), R^{l+1}_TB before E15.
        start_mass: (n_subtasks,), ``Rtil_IT.sum(axis=0)``; equals the row sums of the two blocks
            (the stack identity, tested).
        expected_visits: (n_subtasks, n_interior), V = Rtil_IT^T F.
    """

    subtask_to_subtask: np.ndarray
    subtask_to_boundary: np.ndarray
    start_mass: np.ndarray
    expected_visits: np.ndarray


def first_exit_flows(layer: HierarchyLayer) -> FirstExitFlows:
    """E13-E14 before normalisation, with one LU of ``I - Rtil_II`` (no inverse formed)."""
    if layer.n_subtasks == 0:
        raise ValueError("layer has no subtasks; the top layer has no higher layer")
    aug = layer.augmented_lmdp
    interior = aug.interior_states
    rows = aug.passive_dynamics[interior]
    R_II = sp.csr_array(rows[:, interior])
    R_IB = sp.csr_array(rows[:, layer.lmdp.boundary_states])
    R_IT = np.asarray(rows[:, layer.subtask_states].toarray())
    lu = _passive_lu(R_II)
    visits = lu.solve(np.ascontiguousarray(R_IT), trans="T").T  # (k, n_interior)
    visits = np.maximum(visits, 0.0)
    to_subtask = visits @ R_IT
    to_boundary = np.asarray((R_IB.T @ visits.T).T)
    return FirstExitFlows(
        read_only(to_subtask),
        read_only(to_boundary),
        read_only(R_IT.sum(axis=0)),
        read_only(visits),
    )


def higher_layer_lmdp(
    layer: HierarchyLayer,
    *,
    higher_layer_reward: str = "expected",
    flows: FirstExitFlows | None = None,
) -> LMDP:
    """The LMDP of layer l+1 from layer l (E13-E16).

    Args:
        layer: a layer with subtasks.
        higher_layer_reward: "expected" (E16: expected layer-l interior reward accumulated during
            one abstract step, clipped to ``HIGHER_REWARD_CLIP``) or "constant" (the mean of
            layer l's interior rewards at every higher state).
        flows: reuse a :func:`first_exit_flows` result.

    Returns:
        LMDP with states ``[subtask 0 .. k-1, real boundary of layer l in order]``; interior rows
        are E15's jointly normalised ``[R_TT, R_TB]``; boundary rewards are layer l's.
    """
    if higher_layer_reward not in _HIGHER_REWARDS:
        raise ValueError(
            f"higher_layer_reward must be one of {_HIGHER_REWARDS}; got {higher_layer_reward!r}"
        )
    flows = flows or first_exit_flows(layer)
    lower = layer.lmdp
    k, n_b = layer.n_subtasks, lower.n_boundary
    block = np.hstack([flows.subtask_to_subtask, flows.subtask_to_boundary])
    top = row_normalise(sp.csr_array(block))
    boundary_rows = sp.csr_array(
        (np.ones(n_b), (np.arange(n_b), k + np.arange(n_b))), shape=(n_b, k + n_b)
    )
    passive = sp.vstack([top, boundary_rows], format="csr")
    r_i = lower.state_reward[lower.interior_states]
    if higher_layer_reward == "expected":
        interior_reward = (flows.expected_visits @ r_i) / flows.start_mass
        interior_reward = np.clip(interior_reward, *HIGHER_REWARD_CLIP)
    else:
        interior_reward = np.full(k, r_i.mean())
    reward = np.concatenate([interior_reward, lower.state_reward[lower.boundary_states]])
    return LMDP(passive, reward, k + np.arange(n_b), lower.temperature)


def membership_access(
    labels: object, n_subtasks: int | None = None, *, alpha: float = 0.05
) -> np.ndarray:
    """Access for given subtasks, one per label (e.g. one per room): ``alpha * one_hot(labels)``.

    Args:
        labels: subtask label of every interior state, shape (n_interior,); -1 for none.
        n_subtasks: number of subtasks (default ``labels.max() + 1``).
        alpha: access mass in (0, 1].

    Returns:
        access_matrix of shape (n_interior, n_subtasks).
    """
    values = np.asarray(labels)
    if values.ndim != 1 or not np.issubdtype(values.dtype, np.integer):
        raise TypeError(f"labels must be a 1-D integer array; got {values.dtype}, {values.shape}")
    k = int(values.max()) + 1 if n_subtasks is None else int(n_subtasks)
    if k <= 0 or np.any(values >= k) or np.any(values < -1):
        raise ValueError(
            f"labels must lie in [-1, {k}); got range [{values.min()}, {values.max()}]"
        )
    alpha = _check_alpha(alpha)
    access = np.zeros((values.size, k))
    inside = values >= 0
    access[np.flatnonzero(inside), values[inside]] = alpha
    return access


def build_hierarchy(
    lmdp: LMDP,
    subtasks: Sequence[int | np.ndarray],
    *,
    alpha: float = 0.05,
    boundary_mass: float = 0.05,
    higher_layer_reward: str = "expected",
    nmf_options: NMFOptions | None = None,
) -> Hierarchy:
    """An offline hierarchy: one layer per entry of ``subtasks``, plus the top.

    For each layer l, ``subtasks[l]`` is either an integer k (NMF: factor the layer's full basis
    (E11, copies with ``boundary_mass``, virtual) into k subtasks (E18-E21) and give them access
    ``alpha * D / max(D)`` (E19)) or a raw access matrix of shape (n_interior_l, k) (given
    subtasks, e.g. :func:`membership_access` of the rooms). Then E12 and E8 at layer l, and
    E13-E16 for layer l+1.

    Args:
        lmdp: the base problem (needs a real boundary, which every layer shares).
        subtasks: one entry per layer that gets subtasks; ``len(subtasks) + 1`` layers in all.
        alpha: peak access mass of NMF subtasks, in (0, 1].
        boundary_mass: eps of the full basis fed to NMF.
        higher_layer_reward: "expected" (E16) or "constant"; see :func:`higher_layer_lmdp`.
        nmf_options: NMF settings (:class:`NMFOptions`); default ``NMFOptions()``: scikit-learn's
            KL multiplicative updates from ``init="columns"``, 3 restarts.

    Returns:
        Hierarchy whose every layer's LMDP is a valid LMDP.

    Raises:
        ValueError: k <= 0 or larger than the layer's number of states, alpha outside (0, 1],
            access matrices of the wrong shape, negative or non-finite.
    """
    if not isinstance(lmdp, LMDP):
        raise TypeError(f"lmdp must be an LMDP; got {type(lmdp).__name__}")
    if isinstance(subtasks, (int, np.integer)) or isinstance(subtasks, np.ndarray):
        raise TypeError("subtasks must be a sequence with one entry per layer, e.g. [20, 4]")
    alpha = _check_alpha(alpha)
    if higher_layer_reward not in _HIGHER_REWARDS:
        raise ValueError(
            f"higher_layer_reward must be one of {_HIGHER_REWARDS}; got {higher_layer_reward!r}"
        )
    layers = []
    current = lmdp
    for index, entry in enumerate(subtasks):
        factors = None
        if isinstance(entry, (int, np.integer)) and not isinstance(entry, bool):
            if entry <= 0 or entry > current.n_interior:
                raise ValueError(
                    f"subtasks[{index}] (n_subtasks) must lie in [1, n_interior="
                    f"{current.n_interior}] at layer {index}; got {entry}"
                )
            block = full_basis_block(current, boundary_mass=boundary_mass)
            factors = discover_subtasks(block, int(entry), options=nmf_options)
            access = subtask_access(factors, alpha)
        else:
            access = entry
        layer = augment_layer(current, access, layer=index, subtask_factors=factors)
        layers.append(layer)
        current = higher_layer_lmdp(layer, higher_layer_reward=higher_layer_reward)
    layers.append(augment_layer(current, None, layer=len(layers)))
    return Hierarchy(tuple(layers))
