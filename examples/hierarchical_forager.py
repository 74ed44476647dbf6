"""Run the paper's online agent for a few thousand steps, written out step by step.

One HierarchicalForager on the 20-room corridor (519 states) with its own library. Each step
the forager acts on a read-only view of the library, and the library learns from the
experience the forager returns: the map (seen states), subtasks born every k^0 = 25 new states
and refined by online NMF, and the higher layers' dynamics estimated from the learned map. The
same loop, for any number of foragers, is mlmdp_marl.experiments.loop.step_loop.
"""

import numpy as np

from envs import rooms_foraging_v0
from mlmdp_marl.agents import ForagerConfig, HierarchicalForager
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary

STEPS = 3000

env = rooms_foraging_v0.parallel_env(n_agents=1, max_cycles=STEPS)  # 20 rooms of 5 x 5
layout = env.unwrapped.layout
library = SharedTaskLibrary(
    env.unwrapped.passive_dynamics(),  # only rows of states seen enter the model
    layout.move_table,
    OnlineConfig(),  # the library's settings (tuned defaults: genesis factors (25, 5), ...)
    agents=["forager_0"],
)
forager = HierarchicalForager(
    "forager_0", layout.n_states, condition="online", config=ForagerConfig(), rng=0
)

observations, infos = env.reset(seed=0)
while env.agents:
    view = library.view()  # one snapshot per model version
    actions = {a: forager.act(observations[a], view) for a in env.agents}
    next_observations, rewards, terminations, truncations, infos = env.step(actions)
    for a in sorted(actions):
        experience = forager.observe(observations[a], actions[a], rewards[a], next_observations[a])
        library.record(a, experience)
    library.commit()  # growth and model updates; the view's version moves on a change
    observations = next_observations

view = library.view()
print(f"{STEPS} steps: {infos['forager_0']['goals']} goals")
print(f"map: {library.n_seen} of {layout.n_states} states seen")
print("layers (interior states):", [model.n_interior for model in view.layers])
print("subtasks per layer:", [view.n_subtasks(layer) for layer in range(view.n_layers)])
print("distinct states the forager entered:", int(np.count_nonzero(forager.counts)))
