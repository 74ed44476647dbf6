"""The README's "Foragers sharing one library" snippet: four foragers, one library, a checkpoint.

Copied verbatim from README.md; tests/test_examples.py checks that the two agree.
"""

from mlmdp_marl.agents import ForagerConfig
from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
from shared_library import SharedTaskLibrary

env = make_env(n_agents=4, max_cycles=5000, n_rooms=20)
foragers, libraries = make_foragers(
    "online", env, seed=0, library="shared", forager_config=ForagerConfig(novelty_sharpness=3.0)
)
result = play_foragers(env, foragers, libraries, seed=0, steps=5000, checkpoints=[1000, 5000])
print(result.goals_at, result.subtasks_borrowed)
libraries["forager_0"].save("library.bin")  # atomic, checksummed, self-contained
restored = SharedTaskLibrary.load("library.bin")  # the dynamics and move table are in the file
