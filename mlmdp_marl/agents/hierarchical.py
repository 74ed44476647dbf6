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

import numpy as np

from mlmdp_marl.agents.base import as_generator, check_agent_id
from mlmdp_marl.experience import Experience
from mlmdp_marl.online import layer_desirability
from mlmdp_marl.policies import controlled_row, novelty_log_weights, sample_index

__all__ = ["CONDITIONS", "HierarchicalForager"]

CONDITIONS = ("passive", "explore", "hier", "online")
DENSE_LIMIT = 3000  # base layers up to this size use a shared dense basis once stable
STABLE_STEPS = 25  # own steps a base model must last before its dense basis is formed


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
        self._base_stamp: tuple | None = None
        self._base_age = 0
        self._dense: np.ndarray | None = None

    # ------------------------------------------------------------------ contract
    def act(self, observation: object, view: object) -> int:
        """Sample a next state from the composite policy at ``observation``; return its action."""
        state = self._state(observation, "observation")
        if not hasattr(view, "neighbours") or not hasattr(view, "version"):
            raise TypeError(
                f"view must be a library view (SharedTaskLibrary.view()); got "
                f"{type(view).__name__} for {self.agent_id}"
            )
        self._refresh(view)
        if self._stale:
            self._desirability = layer_desirability(view.layers[0], self._weights)
            self._stale = False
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
        state = self._state(observation, "observation")
        state_next = self._state(observation_next, "observation_next")
        self.counts[state_next] += 1.0
        self._base_age += 1
        if view is not None and self._version == view.version and self._weights.size:
            self._update_count(view, state_next)
        self._since_refresh += 1
        return Experience(state, state_next, float(reward))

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
        cfg = view.config
        base = view.layers[0]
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
        counts = self._counts(view)[base.states]
        base_sharpness = 0.0 if self.condition == "hier" else cfg.novelty_sharpness
        log_w = novelty_log_weights(counts, base_sharpness)
        use_weights_form = cfg.hierarchy == "weights" and self.condition in ("hier", "online")
        if use_weights_form:
            log_w = log_w + self._instruction_log_factor(view, counts)
        self._weights = np.exp(log_w)
        if self._dense is not None:
            self._desirability = self._dense @ self._weights + base.frontier_desirability
        else:
            self._desirability = layer_desirability(base, self._weights)
        self._stale = False
        self._instruction = None
        self._hl_desirability = None

    def _higher_desirabilities(self, view: object, counts: np.ndarray) -> list[np.ndarray | None]:
        """u^l for every layer l >= 1, top-down (weights form at every layer, spec I.4)."""
        cfg = view.config
        layers = view.layers
        occupancy = [counts]
        for layer in range(1, len(layers)):
            occupancy.append(view.occupancy[layer - 1].T @ occupancy[layer - 1])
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
            u[layer] = layer_desirability(model, np.exp(log_w))
        return u

    @staticmethod
    def _composed_log_factor(membership: np.ndarray, upper: np.ndarray, kappa: float):
        drive = membership @ upper
        peak = drive.max() if drive.size else 0.0
        if not peak > 0:
            return np.zeros(membership.shape[0])
        with np.errstate(divide="ignore"):
            return kappa * np.maximum(np.log(drive / peak), -700.0 / max(kappa, 1.0))

    def _instruction_log_factor(self, view: object, counts: np.ndarray) -> np.ndarray:
        if len(view.layers) < 2 or view.n_subtasks(0) < 2:
            return np.zeros(counts.size)
        u = self._higher_desirabilities(view, counts)
        return self._composed_log_factor(
            view.membership[0], u[1], view.config.instruction_sharpness
        )

    def _update_count(self, view: object, state_next: int) -> None:
        """Incremental (E22) update of the composed desirability after one visit."""
        local = view.local_index[state_next]
        if local < 0 or self.condition == "hier":
            return
        old = self._weights[local]
        new = old * np.exp(-view.config.novelty_sharpness)
        self._weights[local] = new
        if self._dense is not None:  # rank-one update of z = Z w + z_frontier (E9)
            self._desirability += (new - old) * self._dense[:, local]
        else:
            self._stale = True

    def _neighbour_desirability(self, view: object, targets: np.ndarray) -> np.ndarray:
        """z at the next states; a state not yet modelled is frontier, worth ``frontier_optimism``
        discounted by this forager's visits to it (as its copy weight would be, E22)."""
        local = view.local_index[targets]
        cfg = view.config
        sharpness = 0.0 if self.condition == "hier" else cfg.novelty_sharpness
        frontier = cfg.frontier_optimism * np.exp(-sharpness * self._counts(view)[targets])
        if self._desirability.size == 0:
            return frontier
        return np.where(local >= 0, self._desirability[np.maximum(local, 0)], frontier)

    # ------------------------------------------------------------------ mixture form (Eq. 2)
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
        weights = np.concatenate([passive * u, [frontier * cfg.frontier_optimism]])
        controlled = weights / weights.sum() if weights.sum() > 0 else np.append(passive, frontier)
        instruction = cfg.instruction_scale * (controlled[:-1] - passive)
        self._instruction = instruction
        self._hl_desirability = view.subtask_basis @ np.exp(
            np.clip(instruction / cfg.temperature, -700, 700)
        )
