"""Hierarchical execution (instructions E17, recursive activation)."""

from __future__ import annotations

import numpy as np
import pytest

from mlmdp_marl.execution import (
    RolloutResult,
    activate,
    hierarchical_rollout,
    instruction,
)
from mlmdp_marl.gridworld import FOUR_ROOMS_MAP, grid_lmdp, room_labels
from mlmdp_marl.hierarchy import build_hierarchy
from mlmdp_marl.nmf import NMFOptions

GOAL = (11, 11)  # bottom-right room


@pytest.fixture(scope="module")
def four_rooms():
    lmdp, _ = grid_lmdp(FOUR_ROOMS_MAP, goal_cells=[GOAL])
    labels = room_labels(FOUR_ROOMS_MAP)
    return lmdp, labels


@pytest.fixture(scope="module")
def two_layers(four_rooms):
    lmdp, _ = four_rooms
    return build_hierarchy(lmdp, [4], nmf_options=NMFOptions(max_iter=300))


@pytest.fixture(scope="module")
def three_layers(four_rooms):
    lmdp, _ = four_rooms
    return build_hierarchy(lmdp, [4, 2], nmf_options=NMFOptions(max_iter=300))


def test_instruction_sum_identity(three_layers) -> None:
    """sum_t r_t = beta_r (non-interior mass of P minus that of a), 1e-12."""
    rng = np.random.default_rng(1)
    for upper in three_layers.layers[1:]:
        subtask_reward = rng.normal(size=upper.n_subtasks) if upper.n_subtasks else None
        P = upper.augmented_lmdp.passive_dynamics
        for state in upper.lmdp.interior_states:
            r_t = instruction(upper, int(state), None, subtask_reward, instruction_scale=7.0)
            assert r_t.shape == (upper.lmdp.n_interior,)
            states, a = upper.next_state_distribution(int(state), None, subtask_reward)
            passive = P[[int(state)]].toarray().ravel()[states]
            outside = ~np.isin(states, upper.lmdp.interior_states)
            expected = 7.0 * (passive[outside].sum() - a[outside].sum())
            assert abs(r_t.sum() - expected) < 1e-12


def test_instruction_is_zero_when_the_policy_is_passive(four_rooms) -> None:
    """With a = P (z constant: zero rewards everywhere) r_t = 0."""
    lmdp, _ = four_rooms
    flat = lmdp.with_boundary_reward(np.zeros(1))
    zero = type(lmdp)(flat.passive_dynamics, np.zeros(lmdp.n_states), flat.boundary_states)
    hierarchy = build_hierarchy(zero, [4], nmf_options=NMFOptions(max_iter=100))
    upper = hierarchy.layers[1]
    np.testing.assert_array_equal(upper.lmdp.state_reward, 0.0)
    for state in upper.lmdp.interior_states:
        r_t = instruction(upper, int(state), np.zeros(1))
        assert np.abs(r_t).max() < 1e-12


def test_hierarchical_rollouts_reach_the_goal_from_every_room(two_layers, four_rooms) -> None:
    """4-rooms, k = 4 NMF subtasks, goal in one room: 100 of 100 rollouts from every other
    room reach it within 500 steps."""
    lmdp, labels = four_rooms
    goal_room = labels[lmdp.boundary_states[0]]
    rng = np.random.default_rng(15)
    task = np.zeros(1)
    for room in sorted(set(labels[labels >= 0]) - {goal_room}):
        cells = np.intersect1d(np.flatnonzero(labels == room), lmdp.interior_states)
        results = [
            hierarchical_rollout(two_layers, task, int(rng.choice(cells)), rng, 500)
            for _ in range(100)
        ]
        assert all(result.reached_boundary for result in results), f"room {room}"
        assert all(result.states[-1] == lmdp.boundary_states[0] for result in results)
        assert np.mean([result.activations[1] for result in results]) > 0


def test_at_most_one_activation_per_layer_per_step(three_layers, four_rooms) -> None:
    lmdp, labels = four_rooms
    rng = np.random.default_rng(3)
    total = np.zeros(3, dtype=int)
    for _ in range(20):
        result = hierarchical_rollout(three_layers, np.zeros(1), 0, rng, 300)
        assert isinstance(result, RolloutResult)
        assert result.activations[0] == 0
        assert result.activations[1] <= result.n_steps
        assert result.activations[2] <= result.activations[1]
        assert result.states.size == result.n_steps + 1
        # physical moves only: every step goes to a passive neighbour
        P = lmdp.passive_dynamics
        for s, s_next in zip(result.states[:-1], result.states[1:], strict=True):
            assert P[int(s), int(s_next)] > 0
        total += result.activations
    assert total[2] > 0  # the third layer is used


def test_activate_recurses_and_recomposes(three_layers) -> None:
    """Activating layer 1 sends down E17 from its (possibly re-instructed) policy."""
    rng = np.random.default_rng(0)
    task = np.zeros(1)
    rewards = [np.zeros(layer.n_subtasks) for layer in three_layers.layers]
    counts = np.zeros(3, dtype=int)
    for state in range(4):
        sent = activate(three_layers, 1, state, task, rewards, rng, counts=counts)
        np.testing.assert_allclose(
            sent, instruction(three_layers.layers[1], state, task, rewards[1]), atol=1e-12
        )
    assert counts[1] == 4 and counts[2] <= 4
    top = activate(three_layers, 2, 1, task, rewards, rng)
    np.testing.assert_allclose(top, instruction(three_layers.layers[2], 1, task))


def test_rollout_is_deterministic_given_the_generator(two_layers) -> None:
    a = hierarchical_rollout(two_layers, np.zeros(1), 0, np.random.default_rng(9), 200)
    b = hierarchical_rollout(two_layers, np.zeros(1), 0, np.random.default_rng(9), 200)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.activations, b.activations)


def test_rejects_bad_arguments(two_layers) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="start"):
        hierarchical_rollout(
            two_layers, np.zeros(1), int(two_layers.layers[0].lmdp.boundary_states[0]), rng
        )
    with pytest.raises(ValueError, match="boundary_reward"):
        hierarchical_rollout(two_layers, np.zeros(2), 0, rng)
    with pytest.raises(TypeError, match="rng"):
        hierarchical_rollout(two_layers, np.zeros(1), 0, 0)
    with pytest.raises(TypeError, match="hierarchy"):
        hierarchical_rollout(two_layers.layers[0], np.zeros(1), 0, rng)
    with pytest.raises(ValueError, match="max_steps"):
        hierarchical_rollout(two_layers, np.zeros(1), 0, rng, -1)
    with pytest.raises(ValueError, match="instruction_scale"):
        instruction(two_layers.layers[1], 0, None, instruction_scale=0.0)
    with pytest.raises(ValueError, match="interior state"):
        instruction(two_layers.layers[1], 4)
