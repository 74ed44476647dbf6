"""Solve a small first-exit LMDP exactly, read its optimal policy and follow it.

A corridor of 12 states with an exit at each end: the right one pays nothing, the left one
-3. The exact solve (E2) gives the desirability z = exp(V / lambda); the optimal policy is
Eq. 1 of the paper, a*(s'|s) = p(s'|s) z(s') / G[z](s). The power iteration (E4) is the
independent reference. Runs in about a second.
"""

import numpy as np
import scipy.sparse as sp

from mlmdp_marl import LMDP, optimal_policy, power_iteration, sample_next_state, solve_desirability

n = 12  # states 0 and n - 1 are the exits
rows, cols, probs = [], [], []
for s in range(1, n - 1):  # interior: stay, left or right with equal probability
    for t in (s - 1, s, s + 1):
        rows.append(s)
        cols.append(t)
        probs.append(1 / 3)
for b in (0, n - 1):  # boundary rows are ignored by the solve (absorbing)
    rows.append(b)
    cols.append(b)
    probs.append(1.0)
passive = sp.csr_array((probs, (rows, cols)), shape=(n, n))

reward = np.full(n, -0.1)  # r_i per step
reward[0], reward[n - 1] = -3.0, 0.0  # r_b of the two exits
lmdp = LMDP(passive, state_reward=reward, boundary_states=[0, n - 1], temperature=1.0)

solution = solve_desirability(lmdp)
reference = power_iteration(lmdp)
print("z      :", np.round(solution.desirability, 4))
print(
    "max |log z - log z_power| =",
    np.abs(solution.log_desirability - reference.log_desirability).max(),
)

policy = optimal_policy(lmdp, solution.log_desirability)  # CSR, rows sum to one
s = 3
print(f"passive row of state {s}:", passive[[s]].toarray().round(3).ravel()[s - 1 : s + 2])
print(f"optimal row of state {s}:", policy[[s]].toarray().round(3).ravel()[s - 1 : s + 2])

rng = np.random.default_rng(0)
state, path = 5, [5]
while state not in (0, n - 1):
    state = sample_next_state(policy, state, rng)
    path.append(state)
print("one rollout from state 5:", path)
