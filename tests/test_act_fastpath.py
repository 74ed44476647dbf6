"""HierarchicalForager's fast act path draws exactly what the numpy reference path draws.

The reference is the original array code, still used for rows longer than ``_FAST_ROW``: with
``_FAST_ROW = 0`` every row takes it. Both runs must give the same actions, the same generator
state, the same composed task and the same library.
"""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from library_fixtures import MIXTURE, SMALL_CONFIG, rooms_env, run_loop

from mlmdp_marl.agents import hierarchical
from mlmdp_marl.agents.hierarchical import _draw
from mlmdp_marl.experiments.episodes import make_foragers
from mlmdp_marl.online import OnlineConfig
from mlmdp_marl.policies import sample_index

CONFIGS = {
    "weights": SMALL_CONFIG,
    "mixture": MIXTURE,
    "alpha-shared": OnlineConfig(
        genesis_factors=(3, 2), passive_weight=0.125, count_scope="shared"
    ),
}


def run(condition, config, steps=400, seed=3):
    env = rooms_env(n_agents=2)
    foragers, libraries = make_foragers(condition, env, seed, config=config)
    observations, _ = env.reset(seed=seed)
    log, _ = run_loop(env, foragers, libraries, observations, steps)
    library = libraries["forager_0"]
    state = {
        a: (
            f.rng.bit_generator.state,
            f.counts.tobytes(),
            f.activations,
            None if condition == "passive" else np.asarray(f._desirability).tobytes(),
        )
        for a, f in foragers.items()
    }
    factors = [
        (fp.subtask_factor.tobytes(), fp.mixing_factor.tobytes()) for fp in library.view().factors
    ]
    return log, state, factors


@pytest.mark.parametrize("form", sorted(CONFIGS))
@pytest.mark.parametrize("condition", ["online", "explore", "hier", "passive"])
def test_fast_path_matches_the_numpy_reference(monkeypatch, condition, form) -> None:
    fast = run(condition, CONFIGS[form])
    monkeypatch.setattr(hierarchical, "_FAST_ROW", 0)  # every row through the array code
    reference = run(condition, CONFIGS[form])
    assert fast[0] == reference[0]
    assert fast[1] == reference[1]
    assert fast[2] == reference[2]


def test_draw_is_sample_index() -> None:
    rng = np.random.default_rng(0)
    for _ in range(3000):
        n = int(rng.integers(1, 8))
        weights = rng.random(n) * 10.0 ** rng.integers(-300, 3, n)
        if rng.random() < 0.2:
            weights[rng.integers(n)] *= -1  # unsorted cumulative sums: numpy's search
        if rng.random() < 0.2:
            weights[rng.integers(n)] = 0.0
        seed = int(rng.integers(2**32))
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        assert _draw(weights.tolist(), a) == sample_index(weights, b)
        assert a.bit_generator.state == b.bit_generator.state


@pytest.mark.parametrize("form", ["weights", "mixture"])
def test_a_copied_or_pickled_forager_continues_identically(form) -> None:
    env = rooms_env(n_agents=1)
    foragers, libraries = make_foragers("online", env, 4, config=CONFIGS[form])
    observations, _ = env.reset(seed=4)
    _, observations = run_loop(env, foragers, libraries, observations, 150)
    (agent,) = foragers
    forager, library = foragers[agent], libraries[agent]
    clones = [copy.deepcopy(forager), pickle.loads(pickle.dumps(forager))]
    view = library.view()
    state = observations[agent]
    expected = [forager.act(state, view) for _ in range(60)]
    for clone in clones:
        assert [clone.act(state, view) for _ in range(60)] == expected
