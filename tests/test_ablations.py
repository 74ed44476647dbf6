"""reveal_map: the learned-versus-known-map ablation of issue 5."""

from __future__ import annotations

import numpy as np
import pytest

from envs import rooms_foraging_v0
from mlmdp_marl.experience import Experience
from mlmdp_marl.experiments.ablations import CARTOGRAPHER, reveal_map
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary


def _library(n_rooms: int = 4) -> tuple[SharedTaskLibrary, object]:
    env = rooms_foraging_v0.parallel_env(n_rooms=n_rooms, max_cycles=100)
    library = SharedTaskLibrary.from_env(env, OnlineConfig())
    return library, env.unwrapped.layout


def test_reveal_map_models_every_state_with_distinct_subtasks():
    library, layout = _library()
    reveal_map(library, layout)
    assert library.n_seen == layout.n_states
    k0 = OnlineConfig().genesis_factors[0]
    assert library.n_subtasks(0) == layout.n_states // k0
    assert set(library.subtask_creators(0)) == {CARTOGRAPHER}
    view = library.view()
    assert view.layers[0].n_interior == layout.n_states
    D = np.asarray(library._factors[0].subtask_factor)
    # one batch per genesis: the columns were refined apart, none is a copy of another
    gaps = [np.abs(D[:, i] - D[:, j]).max() for i in range(D.shape[1]) for j in range(i)]
    assert min(gaps) > 1e-3 * D.max()


def test_reveal_map_is_deterministic():
    a, layout = _library()
    b, _ = _library()
    reveal_map(a, layout)
    reveal_map(b, layout)
    np.testing.assert_array_equal(a._factors[0].subtask_factor, b._factors[0].subtask_factor)


def test_reveal_map_needs_an_empty_library_and_the_same_layout():
    library, layout = _library()
    library.join("forager_x")
    library.record("forager_x", Experience(0, 0))
    library.commit()
    with pytest.raises(ValueError, match="empty library"):
        reveal_map(library, layout)
    other, _ = _library()
    _, bigger = _library(n_rooms=6)
    with pytest.raises(ValueError, match="states"):
        reveal_map(other, bigger)
