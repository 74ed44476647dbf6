"""A forager hundreds of nats from the desirable copies still follows their gradient.

With copy weights normalised at their global maximum, z around a forager that is far (in nats)
from the most desirable copies underflows to 0 and its policy falls back to the passive walk;
``forager_kernels.range_scaled`` rescales the weights so that z is ~1 at the forager.
"""

from __future__ import annotations

import numpy as np
import pytest

from envs import grid_foraging_v0
from mlmdp_marl.agents.config import ForagerConfig
from mlmdp_marl.agents.hierarchical import HierarchicalForager
from mlmdp_marl.experiments.ablations import reveal_map
from mlmdp_marl.experiments.episodes import library_for
from mlmdp_marl.forager_kernels import FLUSH_NATS, LOG_TOP, LOW_DESIRABILITY, range_scaled
from mlmdp_marl.online import OnlineConfig

# raw counts (hundreds of visits x beta_f 3 put the desirable copies hundreds of nats away)
RAW_COUNTS = ForagerConfig(novelty_form="count", novelty_sharpness=3.0)

LENGTH = 600
CORRIDOR = "\n".join(["#" * (LENGTH + 2), "#S" + "." * (LENGTH - 1) + "#", "#" * (LENGTH + 2)])


def _in_range(log_w: np.ndarray, Z: np.ndarray, here: int, near_max: float):
    """range_scaled for one forager on a basis Z with no frontier: (log w, scale, z = Z w)."""
    out, scale = range_scaled(log_w, lambda shift: (Z @ np.exp(log_w + shift))[here], near_max)
    return out, scale, Z @ np.exp(out)


def test_in_range_leaves_representable_desirabilities_alone() -> None:
    Z = np.array([[0.5, 0.1, 0.0], [0.1, 0.5, 0.1], [0.0, 0.1, 0.5]])
    log_w = np.array([0.0, -3.0, -10.0])
    out, scale, z = _in_range(log_w, Z, 2, -10.0)
    np.testing.assert_array_equal(out, log_w)
    assert scale == 1.0
    np.testing.assert_array_equal(z, Z @ np.exp(log_w))


def test_in_range_brings_z_at_the_forager_back_to_one() -> None:
    # a chain: the desirable copy (state 0) is 690 nats from the forager (state 2)
    Z = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [np.exp(-690.0), 0.0, 0.5]])
    log_w = np.array([0.0, -2000.0, -3000.0])
    out, scale, z = _in_range(log_w, Z, 2, -3000.0)
    assert Z[2] @ np.exp(log_w) < LOW_DESIRABILITY
    assert z[2] == pytest.approx(1.0)  # shifted by exactly -log z
    assert scale == pytest.approx(np.exp(690.0))
    assert out[0] == pytest.approx(690.0)
    assert out[1] == out[2] == -np.inf  # more than FLUSH_NATS below z at the forager


def test_in_range_puts_the_top_weight_at_the_limit_when_z_underflowed() -> None:
    Z = np.array([[0.5, 0.0], [np.exp(-700.0), 0.5]])  # the best copy is 700 nats away
    log_w = np.array([-100.0, -2000.0])  # ... and the forager's own 1,900 nats below it
    assert (Z @ np.exp(log_w))[1] == 0.0
    out, scale, z = _in_range(log_w, Z, 1, -2000.0)
    assert out[0] == pytest.approx(LOG_TOP)
    assert z[1] == pytest.approx(np.exp(LOG_TOP - 700.0), rel=1e-9)
    assert out[1] == -np.inf  # 1,891 nats below z at the forager
    assert scale == pytest.approx(np.exp(LOG_TOP))


def test_in_range_falls_back_to_the_own_subtask() -> None:
    Z = np.array([[0.5, 0.0], [0.0, 0.5]])  # the best copy cannot reach the forager at all
    log_w = np.array([0.0, -3000.0])
    out, scale, z = _in_range(log_w, Z, 1, -3000.0)
    assert out[1] == 0.0 and z[1] == pytest.approx(0.5)
    assert out[0] == LOG_TOP  # clipped: only here does the shift change the policy
    assert scale == pytest.approx(np.exp(LOG_TOP))
    assert FLUSH_NATS > 0


@pytest.mark.parametrize("condition", ["explore", "online"])
def test_a_forager_far_from_novelty_walks_towards_it(condition: str) -> None:
    env = grid_foraging_v0.parallel_env(layout=CORRIDOR, max_cycles=400)
    observations, _ = env.reset(seed=0)
    layout = env.unwrapped.layout
    library = library_for(env, OnlineConfig())
    reveal_map(library, layout)
    agent = env.agents[0]
    forager = HierarchicalForager(
        agent, layout.n_states, condition=condition, config=RAW_COUNTS, rng=0
    )
    start = layout.state_of(1, 60)
    forager.counts[: layout.state_of(1, 500)] = 400.0  # only the far end is novel
    env.unwrapped.positions[agent] = start
    state, view = start, library.view()
    for _ in range(200):
        action = forager.act(np.int64(state), view)
        state = int(layout.move_table[state, action])
    # z as act reads it, kept up to date step by step (whole solve at the recomposition, one
    # column per visit after it when far), equals a dense solve with the current weights
    from test_forager_recompute import dense_copy_basis

    from mlmdp_marl.agents.tables import state_table

    base = view.layers[0]
    table = state_table(view, state)
    z_reference = dense_copy_basis(base) @ forager.weights
    z_reference += forager.frontier_scale * base.frontier_desirability
    modelled = table.local >= 0
    np.testing.assert_allclose(
        forager._targets_z(view, table)[modelled],
        z_reference[table.local[modelled]],
        rtol=1e-9,
    )
    z_next = forager.desirability_at(view, start)
    assert np.all((0 < z_next) & (z_next < np.inf))
    # A passive walk would be within about +-30 cells after 200 steps; the gradient wins.
    assert layout.cell_of(state)[1] - 60 > 100


def test_a_far_forager_next_to_the_frontier_reads_z_once() -> None:
    """Far mode on a map learned in part: z = Z w + s z_frontier, the frontier term once."""
    from test_forager_recompute import dense_copy_basis

    from mlmdp_marl.agents.tables import state_table
    from mlmdp_marl.experience import Experience

    env = grid_foraging_v0.parallel_env(layout=CORRIDOR, max_cycles=400)
    env.reset(seed=0)
    layout = env.unwrapped.layout
    library = library_for(env, OnlineConfig())
    agent = sorted(env.unwrapped.possible_agents)[0]
    cells = [layout.state_of(1, c) for c in range(1, 401)]  # 400 of the 600 cells
    for state in cells:
        library.record(agent, Experience(state, state))
    for _ in range(40):
        library.commit()
    view = library.view()
    base = view.layers[0]
    assert base.n_interior == 400 and base.frontier_desirability.max() > 0
    forager = HierarchicalForager(
        agent, layout.n_states, condition="explore", config=RAW_COUNTS, rng=0
    )
    forager.counts[: layout.state_of(1, 300)] = 400.0  # novelty only near the frontier
    state = layout.state_of(1, 20)
    forager.act(np.int64(state), view)
    assert forager._far  # the desirable copies are hundreds of nats away
    for _ in range(5):  # a few visits: the whole z is kept up to date column by column
        action = forager.act(np.int64(state), view)
        nxt = int(layout.move_table[state, action])
        forager.observe(np.int64(state), action, 0.0, np.int64(nxt), view)
        state = nxt
    table = state_table(view, state)
    modelled = table.local >= 0
    z_reference = dense_copy_basis(base) @ forager.weights
    z_reference += forager.frontier_scale * base.frontier_desirability
    np.testing.assert_allclose(
        forager._targets_z(view, table)[modelled], z_reference[table.local[modelled]], rtol=1e-9
    )
