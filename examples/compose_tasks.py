"""Compose tasks from a task basis: a new task's optimal policy with no further solve.

Four rooms with three goal cells. The task basis (E8) holds one task per goal ("reach this
goal"); any task that only re-weights the goals is then z = Z w (E9), with the weights in
*exponentiated* space: w = exp(r_b / lambda). The composed desirability equals a direct solve
of the new task to rounding, in linear and in log space (compose_log never overflows).
"""

import numpy as np

from mlmdp_marl import (
    compose,
    compose_log,
    fit_task_weights,
    optimal_policy,
    solve_desirability,
    solve_task_basis,
)
from mlmdp_marl.gridworld import FOUR_ROOMS_MAP, grid_lmdp

goals = [(1, 1), (1, 11), (11, 11)]
lmdp, cells = grid_lmdp(FOUR_ROOMS_MAP, goal_cells=goals, state_reward=-0.1)
basis = solve_task_basis(lmdp)  # Q_b = I: column j is "reach goal j"
print(f"{lmdp.n_states} states, {basis.n_tasks} basis tasks")

# A new task: the three goals pay 0, -1 and -2. Its weights are exp(r_b / lambda).
new_reward = np.array([0.0, -1.0, -2.0])
weights = np.exp(new_reward / lmdp.temperature)
z_composed = compose(basis, weights)
log_z_composed = compose_log(basis, np.log(weights))

direct = solve_desirability(lmdp, np.exp(new_reward))
print("max |z composed - z solved|         =", np.abs(z_composed - direct.desirability).max())
print(
    "max |log z composed - log z solved| =", np.abs(log_z_composed - direct.log_desirability).max()
)

# The weights of a task given by its boundary desirabilities (E10: non-negative least squares).
fit = fit_task_weights(basis, np.exp(new_reward))
print("fitted weights:", np.round(fit.task_weights, 4), "residual", fit.residual)

# Composition is linear in the boundary *desirabilities*, not in the rewards: half of task 1
# plus half of task 2 is the task whose exp(r_b) is the average, not the average reward.
r1, r2 = np.array([0.0, -2.0, -2.0]), np.array([-2.0, -2.0, 0.0])
half_and_half = 0.5 * compose(basis, np.exp(r1)) + 0.5 * compose(basis, np.exp(r2))
exp_blend = solve_desirability(lmdp, 0.5 * np.exp(r1) + 0.5 * np.exp(r2)).desirability
raw_blend = solve_desirability(lmdp, np.exp(0.5 * r1 + 0.5 * r2)).desirability
print("max |composed - exponentiated blend| =", np.abs(half_and_half - exp_blend).max())
print("max |composed - raw-reward blend|    =", np.abs(half_and_half - raw_blend).max())

policy = optimal_policy(lmdp, log_z_composed)
start = int(np.flatnonzero((cells == [5, 3]).all(axis=1))[0])
row = policy[[start]]
moves = {
    tuple(int(x) for x in cells[j]): round(float(p), 3)
    for j, p in zip(row.indices, row.data, strict=True)
}
print("optimal next cells from (5, 3):", moves)
