"""Build an offline hierarchy two ways and execute it: NMF subtasks and given rooms.

Four rooms with the goal in the bottom-right room. Layer 0's subtasks are either discovered
by NMF of the full basis (E18-E21) or given as the rooms (membership_access); the layer above
is built by the first-exit formulas E13-E16. hierarchical_rollout then runs the hierarchy: a
base step that enters a subtask state activates the layer above, which sends an instruction
(E17) down and the base layer recomposes its task. Runs in a few seconds.
"""

import numpy as np

from mlmdp_marl import build_hierarchy, hierarchical_rollout, membership_access
from mlmdp_marl.gridworld import FOUR_ROOMS_MAP, grid_lmdp, room_labels

lmdp, cells = grid_lmdp(FOUR_ROOMS_MAP, goal_cells=[(11, 11)], state_reward=-0.1)
interior = lmdp.interior_states
labels = room_labels(FOUR_ROOMS_MAP)[interior]  # -1 on the four door cells

hierarchies = {
    "NMF, k = 4": build_hierarchy(lmdp, [4]),
    "rooms given": build_hierarchy(lmdp, [membership_access(labels, alpha=0.05)]),
}
start = int(np.flatnonzero((cells == [1, 1]).all(axis=1))[0])  # the far (top-left) room
task = np.zeros(lmdp.n_boundary)  # r_b of the goal
for name, hierarchy in hierarchies.items():
    print(name, hierarchy)
    layer = hierarchy.layers[0]
    if layer.subtask_factors is not None:  # which room each NMF subtask covers most
        D = layer.subtask_factors.subtask_desirability
        rooms = [
            int(np.bincount(labels[labels >= 0], D[labels >= 0, t]).argmax()) for t in range(4)
        ]
        print("  main room of each NMF subtask:", rooms)
    rng = np.random.default_rng(0)
    steps, reached, activations = [], 0, 0
    for _ in range(20):
        result = hierarchical_rollout(hierarchy, task, start, rng, max_steps=500)
        steps.append(result.n_steps)
        reached += result.reached_boundary
        activations += int(result.activations[1])
    print(
        f"  20 rollouts from (1, 1): {reached} reached the goal, median"
        f" {np.median(steps):.0f} steps, {activations / 20:.1f} activations of layer 1 each"
    )
