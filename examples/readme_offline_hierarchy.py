"""The README's "Offline hierarchies" snippet: NMF subtasks of four rooms, drawn to subtasks.png.

Copied verbatim from README.md; tests/test_examples.py checks that the two agree.
"""

from mlmdp_marl import build_hierarchy, hierarchical_rollout, plot_subtasks
from mlmdp_marl.gridworld import FOUR_ROOMS_MAP, grid_lmdp

lmdp, cells = grid_lmdp(FOUR_ROOMS_MAP, goal_cells=[(11, 11)])
hierarchy = build_hierarchy(lmdp, [4])  # 4 subtasks by KL-NMF of the full basis, 2 layers
plot_subtasks(hierarchy, cells, "subtasks.png")  # desirability heatmaps of the subtasks (Fig. 3d)
