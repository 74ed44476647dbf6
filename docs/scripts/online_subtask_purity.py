"""How room-like are the online subtasks? Purity of argmax membership after 10,000 steps.

Usage: python docs/scripts/online_subtask_purity.py
"""

import numpy as np

from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
from mlmdp_marl.online import OnlineConfig

for seed in (0, 1):
    env = make_env(n_agents=1, max_cycles=10000)
    f, l = make_foragers("online", env, seed, config=OnlineConfig())
    play_foragers(env, f, l, seed=seed, steps=10000, checkpoints=[10000])
    lib = l["forager_0"]
    v = lib.view()
    layout = env.unwrapped.layout
    states = v.layers[0].states
    D = v.factors[0].subtask_factor
    rooms = np.array([layout.room_of(int(s)) for s in states])
    label = D.argmax(axis=1)
    ok = rooms >= 0
    purity = []
    for r in range(layout.n_rooms):
        lab = label[rooms == r]
        purity.append(np.bincount(lab).max() / lab.size)
    mass = []
    for t in range(D.shape[1]):
        col = D[:, t] / D[:, t].sum()
        mass.append(max(col[rooms == r].sum() for r in range(layout.n_rooms)))
    distinct = len(set(np.bincount(label[rooms == r]).argmax() for r in range(layout.n_rooms)))
    print(
        f"seed {seed}: subtasks {D.shape[1]}, room purity min {min(purity):.2f} mean {np.mean(purity):.2f}, factor max-room mass min {min(mass):.2f} mean {np.mean(mass):.2f}, rooms with distinct majority factor {distinct}/20; layer1 {v.layers[1].n_interior} states, layer2 {v.layers[2].n_interior}"
    )
