"""Hierarchical execution of an offline hierarchy (Saxe et al. 2017; E17).

    (E17)  r_t^l = beta_r ( a^{l+1}_I(.|s^{l+1}) - P^{l+1}_I(.|s^{l+1}) )

The instruction a layer sends down is the difference between its controlled and passive next-state
distributions at its current state, restricted to its interior states (the subtasks of the layer
below), times ``instruction_scale`` (beta_r). Both rows are the augmented rows (E12) that the
layer's policy is computed on, so a = P gives r = 0. The layer below then recomposes its task
(E9-E10 with Q_aug = I): log task weights ``[r_b, r_t] / lambda``.

One physical step at base state s (docs/algorithm.md, section 4), for any depth of stack:
1. sample x ~ a^0(.|s) over [interior, boundary, subtasks];
2. if x is subtask t: activate layer 1 at t (no time passes, s does not move). An activated layer
   l at state t samples y ~ a^l(.|t); if y is one of its own subtasks u, it activates layer l+1 at
   u and takes its instruction; then it emits (E17) to layer l-1. Afterwards layer 0 samples its
   move again with the subtask mass masked out and renormalised, so every layer is activated at
   most once per physical step;
3. move to x; a real boundary state ends the episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mlmdp_marl.hierarchy import Hierarchy, HierarchyLayer

__all__ = [
    "DEFAULT_INSTRUCTION_SCALE",
    "RolloutResult",
    "activate",
    "hierarchical_rollout",
    "instruction",
]

DEFAULT_INSTRUCTION_SCALE = 30.0  # 30 measured better than 10 (benchmarks/RESULTS.md)


def instruction(
    layer: HierarchyLayer,
    state: int,
    boundary_reward: object | None = None,
    subtask_reward: object | None = None,
    *,
    instruction_scale: float = DEFAULT_INSTRUCTION_SCALE,
) -> np.ndarray:
    """The instruction r_t sent down by ``layer`` at ``state`` (E17).

    Args:
        layer: the higher layer (l+1), at which ``state`` is an interior state.
        state: its current state s^{l+1} (a subtask of the layer below).
        boundary_reward: the task's real boundary rewards, shape (n_boundary,).
        subtask_reward: the task of ``layer``'s own subtasks (from the layer above it), if any.
        instruction_scale: beta_r > 0.

    Returns:
        r_t of shape (layer.lmdp.n_interior,), the new subtask rewards of the layer below.
        ``sum(r_t) = beta_r * (non-interior mass of P minus that of a)`` (tested).
    """
    if not (np.isfinite(instruction_scale) and instruction_scale > 0):
        raise ValueError(f"instruction_scale must be finite and > 0; got {instruction_scale}")
    lmdp = layer.lmdp
    if not np.isin(state, lmdp.interior_states):
        raise ValueError(f"state must be an interior state of layer {layer.layer}; got {state}")
    next_states, controlled = layer.next_state_distribution(state, boundary_reward, subtask_reward)
    P = layer.augmented_lmdp.passive_dynamics
    passive = P.data[P.indptr[state] : P.indptr[state + 1]]
    position = np.full(layer.augmented_lmdp.n_states, -1)
    position[lmdp.interior_states] = np.arange(lmdp.n_interior)
    slot = position[next_states]
    inside = slot >= 0
    out = np.zeros(lmdp.n_interior)
    out[slot[inside]] = instruction_scale * (controlled[inside] - passive[inside])
    return out


def activate(
    hierarchy: Hierarchy,
    layer: int,
    state: int,
    boundary_reward: np.ndarray,
    subtask_rewards: list[np.ndarray],
    rng: np.random.Generator,
    *,
    instruction_scale: float = DEFAULT_INSTRUCTION_SCALE,
    counts: np.ndarray | None = None,
) -> np.ndarray:
    """Activate ``layer`` (>= 1) at ``state`` and return its instruction to ``layer - 1``
    (docs/algorithm.md, section 4).

    If the layer has subtasks of its own, it samples one next state of its policy; a sample in its
    subtasks activates ``layer + 1`` first (recursively, once), whose instruction replaces
    ``subtask_rewards[layer]`` in place. Interior and boundary samples are not executed.

    Args:
        hierarchy: the stack.
        layer: the layer to activate (>= 1).
        state: its new current state (the subtask entered by the layer below).
        boundary_reward: the task, shape (n_boundary,).
        subtask_rewards: per layer with subtasks, its current subtask rewards (updated in place
            for layers above ``layer - 1``).
        rng: the caller's generator.
        instruction_scale: beta_r.
        counts: activations per layer, incremented in place if given.
    """
    current = hierarchy.layers[layer]
    if counts is not None:
        counts[layer] += 1
    if current.n_subtasks:
        next_states, probabilities = current.next_state_distribution(
            state, boundary_reward, subtask_rewards[layer]
        )
        sample = int(next_states[rng.choice(next_states.size, p=probabilities)])
        if sample >= current.lmdp.n_states and layer + 1 < hierarchy.n_layers:
            subtask_rewards[layer] = activate(
                hierarchy,
                layer + 1,
                sample - current.lmdp.n_states,
                boundary_reward,
                subtask_rewards,
                rng,
                instruction_scale=instruction_scale,
                counts=counts,
            )
    own = subtask_rewards[layer] if current.n_subtasks else None
    return instruction(current, state, boundary_reward, own, instruction_scale=instruction_scale)


@dataclass(frozen=True)
class RolloutResult:
    """One hierarchical rollout.

    Attributes:
        states: base-layer states visited, start first, shape (n_steps + 1,).
        reached_boundary: whether a real boundary state was entered.
        n_steps: physical steps taken.
        activations: activations of each layer, shape (n_layers,) (entry 0 is always 0).
    """

    states: np.ndarray
    reached_boundary: bool
    n_steps: int
    activations: np.ndarray


def hierarchical_rollout(
    hierarchy: Hierarchy,
    task: object,
    start: int,
    rng: np.random.Generator,
    max_steps: int = 500,
    *,
    instruction_scale: float = DEFAULT_INSTRUCTION_SCALE,
    initial_subtask_reward: float = 0.0,
) -> RolloutResult:
    """Run the hierarchy on a task from ``start``, one physical step at a time
    (docs/algorithm.md, section 4).

    Args:
        hierarchy: the stack (:func:`mlmdp_marl.hierarchy.build_hierarchy`).
        task: real boundary rewards r_b of the base layer, shape (n_boundary,); ``-inf`` allowed.
        start: an interior state of the base layer.
        rng: the caller's ``np.random.Generator``.
        max_steps: cap on physical steps.
        instruction_scale: beta_r of (E17).
        initial_subtask_reward: every layer's subtask reward before its first instruction
            (0: "reach any subtask").

    Returns:
        RolloutResult.
    """
    if not isinstance(hierarchy, Hierarchy):
        raise TypeError(f"hierarchy must be a Hierarchy; got {type(hierarchy).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator; got {type(rng).__name__}")
    base = hierarchy.layers[0]
    boundary_reward = np.asarray(task, dtype=np.float64)
    base.task_log_weights(boundary_reward, None)  # validates the task
    if not np.isin(start, base.lmdp.interior_states):
        raise ValueError(f"start must be an interior state of the base layer; got {start}")
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 0:
        raise ValueError(f"max_steps must be an integer >= 0; got {max_steps!r}")
    subtask_rewards = [
        np.full(layer.n_subtasks, float(initial_subtask_reward)) for layer in hierarchy.layers
    ]
    counts = np.zeros(hierarchy.n_layers, dtype=np.int64)
    is_boundary = np.zeros(base.lmdp.n_states, dtype=bool)
    is_boundary[base.lmdp.boundary_states] = True
    n = base.lmdp.n_states
    state = int(start)
    visited = [state]
    for _ in range(max_steps):
        next_states, probabilities = base.next_state_distribution(
            state, boundary_reward, subtask_rewards[0]
        )
        sample = int(next_states[rng.choice(next_states.size, p=probabilities)])
        if sample >= n:
            if hierarchy.n_layers > 1:
                subtask_rewards[0] = activate(
                    hierarchy,
                    1,
                    sample - n,
                    boundary_reward,
                    subtask_rewards,
                    rng,
                    instruction_scale=instruction_scale,
                    counts=counts,
                )
                next_states, probabilities = base.next_state_distribution(
                    state, boundary_reward, subtask_rewards[0]
                )
            sample = _sample_physical(base, state, next_states, probabilities, rng)
        state = sample
        visited.append(state)
        if is_boundary[state]:
            break
    return RolloutResult(np.array(visited), bool(is_boundary[state]), len(visited) - 1, counts)


def _sample_physical(
    base: HierarchyLayer,
    state: int,
    next_states: np.ndarray,
    probabilities: np.ndarray,
    rng: np.random.Generator,
) -> int:
    """Sample a move with the subtask mass masked out and renormalised (docs/algorithm.md,
    section 4)."""
    physical = next_states < base.lmdp.n_states
    masked = probabilities * physical
    if not masked.sum() > 0:  # all physical mass underflowed: fall back to the passive row
        P = base.augmented_lmdp.passive_dynamics
        masked = P.data[P.indptr[state] : P.indptr[state + 1]] * physical
    masked = masked / masked.sum()
    return int(next_states[rng.choice(next_states.size, p=masked)])
