"""How room-like are the online subtasks? Purity of their argmax membership after 10,000 steps.

Usage: ``python docs/scripts/online_subtask_purity.py`` (docs/RESULTS.md).
"""

from __future__ import annotations

import numpy as np

from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
from mlmdp_marl.online import OnlineConfig


def main() -> None:
    for seed in (0, 1):
        env = make_env(n_agents=1, max_cycles=10_000)
        foragers, libraries = make_foragers("online", env, seed, config=OnlineConfig())
        play_foragers(env, foragers, libraries, seed=seed, steps=10_000, checkpoints=[10_000])
        view = libraries["forager_0"].view()
        layout = env.unwrapped.layout
        D = view.factors[0].subtask_factor
        rooms = np.array([layout.room_of(int(s)) for s in view.layers[0].states])
        label = D.argmax(axis=1)
        purity = [
            np.bincount(label[rooms == r]).max() / (rooms == r).sum() for r in range(layout.n_rooms)
        ]
        mass = [
            max((D[:, t] / D[:, t].sum())[rooms == r].sum() for r in range(layout.n_rooms))
            for t in range(D.shape[1])
        ]
        majority = {int(np.bincount(label[rooms == r]).argmax()) for r in range(layout.n_rooms)}
        print(
            f"seed {seed}: {D.shape[1]} subtasks; room purity min {min(purity):.2f} mean "
            f"{np.mean(purity):.2f}; factor mass in its main room min {min(mass):.2f} mean "
            f"{np.mean(mass):.2f}; rooms with a distinct majority factor "
            f"{len(majority)}/{layout.n_rooms}"
        )


if __name__ == "__main__":
    main()
