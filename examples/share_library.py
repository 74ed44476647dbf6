"""Two foragers with different settings share one library; it is saved, loaded and joined.

The library holds the map, the subtasks and the higher layers that its foragers grow
together; each forager keeps its own counts and its own ForagerConfig (here one explores
more sharply than the other). After 1,500 steps the library is written to a checkpoint
(atomic, checksummed, with the environment's dynamics and both foragers' configs), loaded
back, and a fresh forager (no counts, a new generator) forages on the loaded library.
"""

import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

from envs import rooms_foraging_v0
from mlmdp_marl.agents import ForagerConfig, HierarchicalForager
from mlmdp_marl.experiments.episodes import library_for
from mlmdp_marl.experiments.loop import step_loop
from shared_library import SharedTaskLibrary

env = rooms_foraging_v0.parallel_env(n_agents=2, max_cycles=1500)
n_states = env.unwrapped.layout.n_states
library = library_for(env)  # a SharedTaskLibrary with every agent of env as a member
configs = {
    "forager_0": ForagerConfig(),  # the tuned defaults
    "forager_1": ForagerConfig(novelty_sharpness=10.0),  # a sharper explorer
}
seeds = np.random.SeedSequence(0).spawn(2)
foragers = {
    agent: HierarchicalForager(agent, n_states, config=config, rng=np.random.default_rng(seed))
    for (agent, config), seed in zip(configs.items(), seeds, strict=True)
}
record = step_loop(env, foragers, {agent: library for agent in foragers}, seed=0, steps=1500)
print({agent: len(steps) for agent, steps in record.goal_steps.items()}, "goals in 1,500 steps")
print("layer-0 subtasks created by each forager:", dict(Counter(library.subtask_creators(0))))

with tempfile.TemporaryDirectory() as folder:
    path = Path(folder) / "library.bin"
    library.save(path, forager_configs=configs)
    restored = SharedTaskLibrary.load(path)  # no env needed: the file holds its dynamics
print("restored:", restored)
print(
    "same map and subtasks:",
    restored.n_seen == library.n_seen,
    restored.n_subtasks(0) == library.n_subtasks(0),
)
print("forager configs kept:", restored.forager_configs == configs)

# A fresh forager takes forager_0's place (a member of the library) in a one-forager env;
# SharedTaskLibrary.join(name) admits a forager of another name.
newcomer_env = rooms_foraging_v0.parallel_env(n_agents=1, max_cycles=500)
newcomer = HierarchicalForager("forager_0", n_states, rng=1)
record = step_loop(
    newcomer_env, {"forager_0": newcomer}, {"forager_0": restored}, seed=1, steps=500
)
print(
    "a fresh forager on the loaded library:",
    len(record.goal_steps["forager_0"]),
    "goals in 500 steps",
)
