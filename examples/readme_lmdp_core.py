"""The README's "LMDP core in five lines" snippet: a three-state LMDP solved.

Copied verbatim from README.md; tests/test_examples.py checks that the two agree.
"""

import numpy as np, scipy.sparse as sp
from mlmdp_marl import LMDP, solve_desirability, optimal_policy

P = sp.csr_array(np.array([[0.5, 0.5, 0], [0.25, 0.5, 0.25], [0, 0, 1.0]]))  # rows = from-state
lmdp = LMDP(P, state_reward=np.array([-0.1, -0.1, 0.0]), boundary_states=[2])
solution = solve_desirability(lmdp)  # z = exp(V / lambda), and log z
policy = optimal_policy(lmdp, solution.log_desirability)  # sparse, rows sum to one
