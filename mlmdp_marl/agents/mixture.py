"""The mixture form of the hierarchy: the paper's Eq. 2 with an instruction (E17).

    a_eff(x|s) = alpha_1 p(x|s) + alpha_2 a_explore(x|s) + alpha_3 a_hl(x|s)

The hierarchical component a_hl runs over the next states *and* the layer-0 subtask states
(entered with access mass ``D / max D``, E19): next states are worth z_hl = Z_T exp(r_t / lambda)
(the subtask basis composed with the current instruction), a subtask state exp(r_t / lambda).
Choosing a subtask state activates the higher layer there (the instruction of Eq. E17,
``r_t = beta_r (a^1(.|t) - p^1(.|t))``) and the physical step is drawn again with the new
z_hl. A fresh instruction is zero: "reach any subtask".
"""

from __future__ import annotations

import numpy as np

from mlmdp_marl.forager_kernels import controlled_row, draw_index

__all__ = ["mixture_choice", "activate"]


def _alphas(forager: object) -> np.ndarray:
    alphas = np.array(forager.config.mixture_weights)
    if forager.condition == "hier":
        alphas[1] = 0.0
    return alphas / alphas.sum()


def _hl_targets(view: object, targets: np.ndarray, hl_desirability: np.ndarray) -> np.ndarray:
    """z_hl at the next states; an unmodelled one is worth frontier_optimism x max z_hl."""
    local = view.local_index[targets]
    top = hl_desirability.max() if hl_desirability.size else 1.0
    frontier = view.config.frontier_optimism * top
    return np.where(local >= 0, hl_desirability[np.maximum(local, 0)], frontier)


def mixture_choice(forager: object, view: object, table: object, explore_z: np.ndarray) -> int:
    """The index of the next state drawn from Eq. 2 at ``table``'s state (one or two draws).

    Args:
        forager: the :class:`~mlmdp_marl.agents.hierarchical.HierarchicalForager`.
        view: the library view.
        table: the state's :class:`~mlmdp_marl.agents.tables.StateTable`.
        explore_z: (r,) z of the forager's composed (novelty) task at the next states.
    """
    alphas = _alphas(forager)
    probs = table.probs
    physical = alphas[0] * probs + alphas[1] * controlled_row(probs, explore_z)
    local = table.here
    basis = view.subtask_basis
    ready = (
        basis is not None
        and local >= 0
        and len(view.layers) >= 2
        and view.n_subtasks(0) >= 2
        and basis.shape[0] == view.layers[0].n_interior
    )
    if not ready or alphas[2] == 0:
        return draw_index(physical, forager.rng.random())
    access = view.access[0][local]
    norm = 1.0 + access.sum()
    if forager._instruction is None:
        forager._instruction = np.zeros(view.n_subtasks(0))
        forager._hl_desirability = basis @ np.ones(view.n_subtasks(0))
    z_targets = _hl_targets(view, table.targets, forager._hl_desirability)
    temperature = view.config.temperature
    z_subtasks = np.exp(np.clip(forager._instruction / temperature, -700, 700))
    mass = np.concatenate([probs / norm * z_targets, access / norm * z_subtasks])
    total = mass.sum()
    hl = mass / total if total > 0 else np.concatenate([probs, 0 * access])
    mixed = np.concatenate([physical, np.zeros(access.size)]) + alphas[2] * hl
    choice = draw_index(mixed, forager.rng.random())
    if choice < probs.size:
        return choice
    activate(forager, view, choice - probs.size)
    forager.activations += 1
    z_targets = _hl_targets(view, table.targets, forager._hl_desirability)
    mixed = physical + alphas[2] * controlled_row(probs, z_targets)
    return draw_index(mixed, forager.rng.random())


def activate(forager: object, view: object, subtask: int) -> None:
    """Set the instruction (E17) from the higher layer at ``subtask`` and recompose z_hl (E9)."""
    from mlmdp_marl.agents.hierarchical import higher_desirabilities

    base, higher = view.layers[0], view.layers[1]
    counts = forager._count_source(view)[base.states][None, :]
    here = np.array([view.local_index[forager._here]], dtype=np.int64)
    _, u_one, scales = higher_desirabilities(view, counts, here, forager.config)
    passive = np.asarray(higher.interior_dynamics)[subtask]
    frontier = higher.frontier_mass[subtask] * view.config.frontier_optimism * scales[0]
    weights = np.concatenate([passive * u_one[0], [frontier]])
    total = weights.sum()
    controlled = weights / total if total > 0 else np.append(passive, higher.frontier_mass[subtask])
    instruction = forager.config.instruction_scale * (controlled[:-1] - passive)
    forager._instruction = instruction
    forager._hl_desirability = view.subtask_basis @ np.exp(
        np.clip(instruction / view.config.temperature, -700, 700)
    )
