"""Baseline foragers (random walker, Q-learning, sweeper) and the ``play`` loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import GridLayout, grid_foraging_v0, rooms_foraging_v0
from mlmdp_marl.agents.base import Forager
from mlmdp_marl.agents.qlearning import QLearningForager, boltzmann_probabilities
from mlmdp_marl.agents.random_walker import RandomWalker
from mlmdp_marl.agents.sweeper import SweeperForager
from mlmdp_marl.experiments.loop import play

AGENT = "forager_0"


def rooms_grid_map(n_rows: int, n_cols: int, room_size: int = 5) -> str:
    """A 2D grid of square rooms joined to their 4-neighbours by a door mid-wall."""
    period, middle = room_size + 1, room_size // 2
    lines = []
    for row in range(n_rows * period - 1):
        chars = ""
        for col in range(n_cols * period - 1):
            wall_row, wall_col = row % period == room_size, col % period == room_size
            if wall_row and wall_col:
                chars += "#"
            elif wall_row:
                chars += "D" if col % period == middle else "#"
            elif wall_col:
                chars += "D" if row % period == middle else "#"
            else:
                chars += "S" if (row, col) == (middle, middle) else "."
        lines.append(chars)
    return "\n".join(lines)


def goals_of(env, agent, seed, steps) -> int:
    return play(env, {AGENT: agent}, seed=seed, steps=steps)["goals"][AGENT]


# ------------------------------------------------------------------ Q-learning numbers
def test_one_q_update_by_hand():
    agent = QLearningForager(AGENT, 3, initial_value=0.0, rng=0)
    agent.observe(0, 2, 1.0, 1)  # 0 + 0.1 * (1 + 0.95 * 0 - 0)
    agent.observe(1, 4, 0.0, 0)  # 0 + 0.1 * (0 + 0.95 * 0.1 - 0)
    agent.observe(2, 1, 1.0, 0, terminated=True)  # 0 + 0.1 * (1 - 0): no bootstrap
    expected = np.zeros((3, 5))
    expected[0, 2], expected[1, 4], expected[2, 1] = 0.1, 0.0095, 0.1
    np.testing.assert_allclose(agent.q_values, expected, rtol=0, atol=1e-15)


def test_optimistic_default_is_one_over_one_minus_discount():
    np.testing.assert_allclose(QLearningForager(AGENT, 2, rng=0).q_values, 20.0, rtol=1e-14)
    agent = QLearningForager(AGENT, 1, rng=0)
    agent.observe(0, 3, 0.0, 0)  # 20 + 0.1 * (0 + 0.95 * 20 - 20) = 19.9
    assert agent.q_values[0, 3] == pytest.approx(19.9, abs=1e-12)


def test_boltzmann_probabilities_by_hand():
    agent = QLearningForager(AGENT, 2, initial_value=0.0, temperature=0.1, rng=0)
    agent.observe(0, 1, 1.0, 1)  # Q[0] = [0, 0.1, 0, 0, 0]: weights [1, e, 1, 1, 1]
    e = math.e
    expected = np.array([1, e, 1, 1, 1]) / (4 + e)
    np.testing.assert_allclose(agent.policy(0), expected, rtol=1e-12)
    np.testing.assert_allclose(agent.policy(1), np.full(5, 0.2))
    # Stable at huge Q / tau: no overflow, no NaN.
    np.testing.assert_array_equal(boltzmann_probabilities([1000.0, 0.0], 0.001), [1.0, 0.0])


def test_act_samples_the_boltzmann_policy():
    agent = QLearningForager(AGENT, 2, initial_value=0.0, temperature=0.1, rng=3)
    agent.observe(0, 1, 1.0, 1)
    draws = np.bincount([agent.act(0) for _ in range(40_000)], minlength=5) / 40_000
    np.testing.assert_allclose(draws, agent.policy(0), atol=0.01)


def test_count_bonus_by_hand():
    agent = QLearningForager(
        AGENT, 3, exploration="count", count_bonus=0.5, initial_value=0.0, rng=0
    )
    agent.observe(0, 1, 0.0, 1)  # n(1) = 1: r+ = 0.5, Q = 0.1 * 0.5
    assert agent.q_values[0, 1] == pytest.approx(0.05, abs=1e-15)
    agent.observe(0, 1, 0.0, 1)  # n(1) = 2: r+ = 0.5 / sqrt 2, Q = 0.05 + 0.1 (r+ - 0.05)
    assert agent.q_values[0, 1] == pytest.approx(0.05 + 0.1 * (0.5 / math.sqrt(2) - 0.05))
    agent.observe(1, 0, 1.0, 2)  # n(2) = 1: r+ = 1.5
    assert agent.q_values[1, 0] == pytest.approx(0.15)
    assert agent.state_counts.tolist() == [0, 2, 1]
    plain = QLearningForager(AGENT, 3, initial_value=0.0, count_bonus=0.5, rng=0)
    plain.observe(0, 1, 0.0, 1)  # no bonus without exploration="count"
    assert plain.q_values[0, 1] == 0.0


# -------------------------------------------------------------------- determinism
def make_agents(layout, seed):
    n = layout.n_states
    return {
        "random": RandomWalker(AGENT, n, rng=seed),
        "boltzmann": QLearningForager(AGENT, n, rng=seed),
        "count": QLearningForager(AGENT, n, exploration="count", rng=seed),
        "sweeper": SweeperForager(AGENT, layout, rng=seed),
    }


def recorder(actions: list[int]):
    """An ``after_step`` hook that appends forager_0's action to ``actions``."""

    def after_step(step, observations, chosen, *rest):
        actions.append(chosen[AGENT])

    return after_step


@pytest.mark.parametrize("kind", ["random", "boltzmann", "count", "sweeper"])
def test_same_seed_same_actions(kind):
    env = rooms_foraging_v0.parallel_env(n_rooms=4, max_cycles=1_000)
    runs = []
    for _ in range(2):
        actions: list[int] = []
        agent = make_agents(env.unwrapped.layout, seed=7)[kind]
        result = play(env, {AGENT: agent}, seed=11, after_step=recorder(actions))
        runs.append((actions, result["goal_steps"][AGENT].tolist()))
    assert len(runs[0][0]) == 1_000
    assert runs[0] == runs[1]
    if kind != "sweeper":  # the sweeper uses its generator only for rare ties
        other = make_agents(env.unwrapped.layout, seed=8)[kind]
        actions_other: list[int] = []
        play(env, {AGENT: other}, seed=11, after_step=recorder(actions_other))
        assert actions_other != runs[0][0]


def test_every_baseline_is_a_forager():
    layout = GridLayout.from_rooms_corridor(2, 3)
    for agent in make_agents(layout, seed=0).values():
        assert isinstance(agent, Forager)
        assert agent.observe(0, 0, 0.0, 0, None) is None


# ------------------------------------------------------------------------ sweeper
def test_sweeper_beats_random_walk_on_a_corridor_of_four_rooms():
    # Measured (seeds 0-4, 3,000 steps): sweeper 212-234 goals, random walker 1-4.
    env = rooms_foraging_v0.parallel_env(n_rooms=4, max_cycles=3_000)
    layout = env.unwrapped.layout
    for seed in (0, 1):
        sweeper = goals_of(env, SweeperForager(AGENT, layout, rng=seed), seed, 3_000)
        walker = goals_of(env, RandomWalker(AGENT, layout.n_states, rng=seed), seed, 3_000)
        assert sweeper >= 190
        assert walker <= 15
        assert sweeper >= 10 * walker


def test_sweeper_works_on_a_two_dimensional_grid_of_rooms():
    # 3 x 3 rooms of 5 x 5 (237 states, 12 doors). Measured (seeds 0-4, 3,000 steps): 102-119.
    env = grid_foraging_v0.parallel_env(layout=rooms_grid_map(3, 3), max_cycles=3_000)
    layout = env.unwrapped.layout
    assert (layout.n_rooms, layout.door_states.size) == (9, 12)
    result = play(env, {AGENT: SweeperForager(AGENT, layout, rng=0)}, seed=0)
    assert result["goals"][AGENT] >= 90
    assert result["distinct_states"][AGENT] > 150


def test_sweeper_belief_by_hand():
    layout = GridLayout.from_rooms_corridor(3, 5)  # rooms of 25 cells, 12 rewarded
    sweeper = SweeperForager(AGENT, layout, rng=0)
    np.testing.assert_array_equal(sweeper.room_weights, [1.0, 1.0, 1.0])
    middle_row = [layout.state_of(2, col) for col in range(5)]  # room 0's door row
    for before, after in zip(middle_row[:-1], middle_row[1:], strict=True):
        sweeper.observe(before, 4, 0.0, after)
    # 4 checked cells of room 0 (the start cell is not checked): C(21, 12) / C(25, 12).
    miss = math.comb(21, 12) / math.comb(25, 12)
    np.testing.assert_allclose(sweeper.room_weights, [miss, 1.0, 1.0], rtol=1e-12)
    assert sweeper.checked_states.sum() == 4
    # A reward in room 1 clears the checks and rules room 1 out.
    in_room_1 = layout.state_of(2, 7)
    sweeper.observe(layout.state_of(2, 6), 4, 1.0, in_room_1)
    np.testing.assert_array_equal(sweeper.room_weights, [1.0, 0.0, 1.0])
    assert not sweeper.checked_states.any()
    # It then heads for a room it has not ruled out, along the door row.
    assert sweeper.act(in_room_1) in (3, 4)


def test_sweeper_checks_the_start_cell_by_staying():
    layout = GridLayout("S.")  # one room of 2 cells, 1 rewarded
    sweeper = SweeperForager(AGENT, layout, rng=0)
    assert sweeper.act(0) == 0  # staying checks the start cell at the best rate
    sweeper.observe(0, 0, 0.0, 0)
    assert sweeper.act(0) == 4


# --------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kind", ["random", "boltzmann", "count", "sweeper"])
@pytest.mark.parametrize(
    "observation",
    [np.array([0.0, 1.0], dtype=np.float32), 1.0, True, None, "3", -1, 12, np.int64(12)],
    ids=["coords", "float", "bool", "none", "str", "negative", "too-large", "np-too-large"],
)
def test_agents_reject_bad_observations(kind, observation):
    agent = make_agents(GridLayout.from_rooms_corridor(1, 3), seed=0)[kind]
    assert agent.n_states == 9
    error = (
        ValueError
        if isinstance(observation, (int, np.integer)) and not isinstance(observation, bool)
        else TypeError
    )
    with pytest.raises(error, match="observation"):
        agent.act(observation)
    with pytest.raises(error, match="observation_next"):
        agent.observe(0, 0, 0.0, observation)


@pytest.mark.parametrize("kind", ["random", "boltzmann", "count", "sweeper"])
def test_agents_accept_every_integer_form_of_a_state(kind):
    agent = make_agents(GridLayout.from_rooms_corridor(1, 3), seed=0)[kind]
    for observation in (4, np.int64(4), np.int32(4), np.array(4)):
        assert 0 <= agent.act(observation) < 5


@pytest.mark.parametrize("kind", ["random", "boltzmann", "sweeper"])
def test_agents_reject_bad_actions_and_rewards(kind):
    agent = make_agents(GridLayout.from_rooms_corridor(1, 3), seed=0)[kind]
    with pytest.raises(ValueError, match="action"):
        agent.observe(0, 5, 0.0, 1)
    if kind != "random":
        with pytest.raises(ValueError, match="reward"):
            agent.observe(0, 1, float("nan"), 1)


@pytest.mark.parametrize(
    ("arguments", "error", "word"),
    [
        ({"exploration": "greedy"}, ValueError, "exploration"),
        ({"temperature": 0.0}, ValueError, "temperature"),
        ({"learning_rate": 1.5}, ValueError, "learning_rate"),
        ({"learning_rate": "0.1"}, TypeError, "learning_rate"),
        ({"discount": 1.0}, ValueError, "discount"),
        ({"count_bonus": -0.1}, ValueError, "count_bonus"),
        ({"initial_value": float("inf")}, ValueError, "initial_value"),
        ({"rng": "seed"}, TypeError, "rng"),
        ({"n_states": 0}, ValueError, "n_states"),
        ({"agent_id": 0}, TypeError, "agent_id"),
    ],
    ids=lambda value: str(value) if not isinstance(value, dict) else "-".join(value),
)
def test_q_learning_rejects_bad_arguments(arguments, error, word):
    kwargs = {"agent_id": AGENT, "n_states": 4, **arguments}
    with pytest.raises(error, match=word):
        QLearningForager(**kwargs)


def test_sweeper_rejects_a_non_layout():
    with pytest.raises(TypeError, match="layout"):
        SweeperForager(AGENT, layout=np.zeros((3, 5)))
    with pytest.raises(ValueError, match="reward_fraction"):
        SweeperForager(AGENT, GridLayout.from_rooms_corridor(2, 3), reward_fraction=0.0)


# --------------------------------------------------------------------------- play
def test_play_does_not_depend_on_the_order_of_the_agents_dict():
    env = rooms_foraging_v0.parallel_env(n_rooms=4, n_agents=3, max_cycles=2_000)
    layout = env.unwrapped.layout

    def agents():
        return {
            "forager_0": SweeperForager("forager_0", layout, rng=1),
            "forager_1": QLearningForager("forager_1", layout.n_states, rng=2),
            "forager_2": RandomWalker("forager_2", layout.n_states, rng=3),
        }

    forward = agents()
    backward = dict(reversed(list(agents().items())))
    assert list(backward) == ["forager_2", "forager_1", "forager_0"]
    a = play(env, forward, seed=5, checkpoints=(500, 2_000))
    b = play(env, backward, seed=5, checkpoints=(500, 2_000))
    assert a["steps"] == b["steps"] == 2_000  # ran to truncation
    for key in ("goals", "first_goal_step", "distinct_states"):
        assert a[key] == b[key]
    for agent in a["agents"]:
        np.testing.assert_array_equal(a["goal_steps"][agent], b["goal_steps"][agent])
        np.testing.assert_array_equal(a["goals_at"][agent], b["goals_at"][agent])
    np.testing.assert_array_equal(forward["forager_1"].q_values, backward["forager_1"].q_values)
    # The summaries agree with each other.
    goal_steps = a["goal_steps"]["forager_0"]
    assert a["goals"]["forager_0"] == goal_steps.size == a["goals_at"]["forager_0"][-1] > 0
    assert a["first_goal_step"]["forager_0"] == goal_steps[0]
    assert a["goals_at"]["forager_0"][0] == np.sum(goal_steps <= 500)


def test_play_records_into_libraries_and_calls_the_hook():
    env = rooms_foraging_v0.parallel_env(n_rooms=2, max_cycles=50)
    calls: list[tuple] = []

    class Recording(RandomWalker):
        def observe(self, *args):
            super().observe(*args)
            return {"view": args[-1]}

    class Library:
        n_seen = 0

        def view(self):
            return "view"

        def record(self, agent, experience):
            calls.append(("record", agent, experience["view"]))

        def commit(self):
            calls.append(("commit",))

    agent = Recording(AGENT, env.unwrapped.layout.n_states, rng=0)
    result = play(
        env,
        {AGENT: agent},
        seed=0,
        steps=10,
        libraries={AGENT: Library()},
        after_step=lambda t, *rest: calls.append(("after", t, len(rest))),
    )
    assert result["steps"] == 10
    assert calls[:3] == [("record", AGENT, "view"), ("commit",), ("after", 1, 5)]
    assert len(calls) == 30


def test_play_rejects_mismatched_agents_and_checkpoints():
    env = rooms_foraging_v0.parallel_env(n_rooms=2, n_agents=2, max_cycles=50)
    n = env.unwrapped.layout.n_states
    with pytest.raises(ValueError, match="forager_1"):
        play(env, {AGENT: RandomWalker(AGENT, n, rng=0)}, seed=0)
    both = {a: RandomWalker(a, n, rng=0) for a in env.possible_agents}
    with pytest.raises(ValueError, match="checkpoints"):
        play(env, both, seed=0, steps=10, checkpoints=(20,))
    with pytest.raises(ValueError, match="steps"):
        play(env, both, seed=0, steps=0)
