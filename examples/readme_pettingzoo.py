"""The README's "PettingZoo environments" snippet: four random foragers on the corridor of rooms.

Copied verbatim from README.md; tests/test_examples.py checks that the two agree.
"""

import numpy as np
import pettingzoo
import envs  # registers mlmdp/corridor-v0, mlmdp/rooms_foraging-v0, mlmdp/grid_foraging-v0

env = pettingzoo.make("parallel", "mlmdp/rooms_foraging-v0", n_agents=4)  # 519 states
observations, infos = env.reset(seed=0)  # {"forager_0": array(202), ...}: 0-d int64 arrays
rng = np.random.default_rng(0)
while env.agents:  # 50,000 steps; actions: 0 stay, 1 up, 2 down, 3 left, 4 right
    actions = {agent: int(rng.integers(5)) for agent in env.agents}
    observations, rewards, terminations, truncations, infos = env.step(actions)
print({agent: info["goals"] for agent, info in infos.items()})
