"""The foraging rules and the corridor, pinned by hand-built small maps.

Foragers are steered with shortest paths over ``layout.move_table``; the rewarded cells
are read from ``env.goal_states`` (public, a copy).
"""

from __future__ import annotations

from collections import Counter, deque

import numpy as np
import pytest

from envs import corridor_v0, grid_foraging_v0, rooms_foraging_v0

STAY, UP, DOWN, LEFT, RIGHT = range(5)

# 2 x 8. Room 0: states 0, 1, 6, 7; door 8; room 1: 2, 3, 9, 10; door 11; room 2: 4, 5, 12, 13.
THREE_SQUARE_ROOMS = """
S.#..#..
..D..D..
"""
# 1 x 8. Room 0: states 0, 1; door 2; room 1: 3, 4; door 5; room 2: 6, 7. Starts at 0 and 7.
THREE_PAIRS = "S.D..D.S"
# 1 x 5. Rooms of one cell: room 0 = state 0, room 1 = state 2, room 2 = state 4.
THREE_SINGLE_CELLS = "SD.D."


def path(layout, start: int, targets) -> list[int]:
    """Actions of a shortest path from ``start`` into ``targets`` (BFS over the move table)."""
    targets = set(int(t) for t in targets)
    previous = {start: None}
    queue = deque([start])
    while queue:
        state = queue.popleft()
        if state in targets:
            actions = []
            while previous[state] is not None:
                state, action = previous[state]
                actions.append(action)
            return actions[::-1]
        for action in range(1, 5):
            target = int(layout.move_table[state, action])
            if target not in previous:
                previous[target] = (state, action)
                queue.append(target)
    raise AssertionError(f"no path from {start} to {sorted(targets)}")


def seed_where(make_env, condition, seeds=range(500)):
    """The first seed whose reset satisfies ``condition(env)``, and the reset env."""
    for seed in seeds:
        env = make_env()
        env.reset(seed=seed)
        if condition(env):
            return seed, env
    raise AssertionError("no seed satisfies the condition")


def goal_of(env, agent="forager_0"):
    return env.goal_rooms[agent], env.goal_states[agent].tolist()


# ------------------------------------------------------------------ reward counts
@pytest.mark.parametrize(
    ("room_size", "fraction", "count"),
    [(5, 0.5, 12), (5, 0.2, 5), (5, 1.0, 25), (3, 0.5, 4), (4, 0.5, 8), (10, 0.29, 29)],
)
def test_rewarded_cells_are_floor_of_fraction_and_inside_the_goal_room(room_size, fraction, count):
    env = rooms_foraging_v0.parallel_env(
        n_rooms=4, room_size=room_size, reward_fraction=fraction, n_agents=3
    )
    for seed in range(5):
        _, infos = env.reset(seed=seed)
        for agent in env.agents:
            room, states = goal_of(env, agent)
            assert infos[agent]["goal_room"] == room
            assert len(states) == len(set(states)) == count
            assert {env.layout.room_of(s) for s in states} == {room}


def test_paper_defaults_reward_12_of_25_cells():
    env = rooms_foraging_v0.parallel_env()
    env.reset(seed=0)
    assert len(env.goal_states["forager_0"]) == 12
    assert env.layout.n_states == 519


def test_a_room_too_small_for_the_fraction_is_rejected():
    with pytest.raises(ValueError, match=r"no rewarded cell in room 1 \(1 cells\)"):
        grid_foraging_v0.parallel_env(layout="S...D.", reward_fraction=0.5)


# -------------------------------------------------- collection, removal and redraw
def test_collecting_pays_one_removes_the_rest_and_moves_to_another_room():
    env = grid_foraging_v0.parallel_env(layout=THREE_SQUARE_ROOMS)
    _, infos = env.reset(seed=0)
    room, states = goal_of(env)
    assert len(states) == 2 and infos["forager_0"]["goals"] == 0
    actions = path(env.layout, env.positions["forager_0"], states) or [STAY]
    for index, action in enumerate(actions):
        _, rewards, _, _, infos = env.step({"forager_0": action})
        arrived = index == len(actions) - 1
        assert rewards == {"forager_0": 1.0 if arrived else 0.0}
    assert infos["forager_0"]["goals"] == 1
    new_room, new_states = goal_of(env)
    assert new_room != room and infos["forager_0"]["goal_room"] == new_room
    assert len(new_states) == 2
    assert {env.layout.room_of(s) for s in new_states} == {new_room}
    # the old room's other rewarded cell is gone: walking onto it pays nothing
    leftover = [s for s in states if s != env.positions["forager_0"]]
    for action in path(env.layout, env.positions["forager_0"], leftover):
        _, rewards, _, _, infos = env.step({"forager_0": action})
        assert rewards["forager_0"] == 0.0
    assert env.positions["forager_0"] == leftover[0]


def test_with_two_rooms_the_next_goal_is_always_the_other_room():
    env = grid_foraging_v0.parallel_env(layout="S.D..", reward_fraction=1.0)
    env.reset(seed=1)
    rooms = [env.goal_rooms["forager_0"]]
    for _ in range(6):
        actions = path(env.layout, env.positions["forager_0"], env.goal_states["forager_0"])
        for action in actions or [STAY]:
            _, rewards, _, _, _ = env.step({"forager_0": action})
        assert rewards["forager_0"] == 1.0
        rooms.append(env.goal_rooms["forager_0"])
    assert all(a != b for a, b in zip(rooms, rooms[1:], strict=False))
    assert set(rooms) == {0, 1}


def test_redraws_are_uniform_over_the_other_rooms():
    env = grid_foraging_v0.parallel_env(layout=THREE_SINGLE_CELLS, reward_fraction=1.0)
    env.reset(seed=0)
    transitions = Counter()
    for _ in range(600):
        before = env.goal_rooms["forager_0"]
        actions = path(env.layout, env.positions["forager_0"], env.goal_states["forager_0"])
        for action in actions or [STAY]:
            _, rewards, _, _, _ = env.step({"forager_0": action})
        assert rewards["forager_0"] == 1.0
        transitions[before, env.goal_rooms["forager_0"]] += 1
    assert all(a != b for a, b in transitions)
    # each of the 6 allowed transitions has probability 1/6 overall: about 100 of 600
    assert set(transitions) == {(a, b) for a in range(3) for b in range(3) if a != b}
    assert min(transitions.values()) > 60 and max(transitions.values()) < 140


def test_first_goal_is_uniform_over_all_rooms():
    env = grid_foraging_v0.parallel_env(layout=THREE_SINGLE_CELLS, reward_fraction=1.0)
    counts = Counter()
    for seed in range(300):
        env.reset(seed=seed)
        counts[env.goal_rooms["forager_0"]] += 1
    assert set(counts) == {0, 1, 2} and min(counts.values()) > 70


def test_payment_is_for_the_cell_after_the_step_so_staying_on_a_reward_pays():
    # One room whose cells are all rewarded: the redraw returns to the same room and every
    # cell is rewarded again, so a forager is paid at every step, staying included; the
    # reset itself pays nothing although the forager stands on a rewarded cell.
    env = grid_foraging_v0.parallel_env(layout="S..", reward_fraction=1.0, max_cycles=10)
    _, infos = env.reset(seed=0)
    assert env.goal_states["forager_0"].tolist() == [0, 1, 2]
    assert infos["forager_0"] == {"room": 0, "goal_room": 0, "goals": 0}
    for step, action in enumerate([STAY, RIGHT, UP, RIGHT, RIGHT, LEFT], start=1):
        _, rewards, _, _, infos = env.step({"forager_0": action})
        assert rewards["forager_0"] == 1.0
        assert infos["forager_0"]["goals"] == step


def test_bumping_a_wall_onto_a_reward_counts_as_staying():
    env = grid_foraging_v0.parallel_env(layout="S..", reward_fraction=1.0)
    env.reset(seed=0)
    _, rewards, _, _, _ = env.step({"forager_0": LEFT})  # wall: stays on state 0
    assert env.positions["forager_0"] == 0 and rewards["forager_0"] == 1.0


# ------------------------------------------------------------------ several foragers
def test_independent_goals_belong_to_one_forager_each():
    def condition(env):
        return env.goal_rooms["forager_0"] == 2 and env.goal_rooms["forager_1"] == 0

    _, env = seed_where(
        lambda: grid_foraging_v0.parallel_env(layout=THREE_PAIRS, n_agents=2), condition
    )
    assert env.positions == {"forager_0": 0, "forager_1": 7}
    own = env.goal_states["forager_0"].tolist()
    other = env.goal_states["forager_1"].tolist()
    # forager_1 steps onto forager_0's reward (in room 2) and forager_0 onto room 0 cells:
    # neither is paid, nothing is removed.
    move_1 = LEFT if own == [6] else STAY
    _, rewards, _, _, _ = env.step({"forager_0": STAY, "forager_1": move_1})
    assert env.positions["forager_1"] in own
    assert rewards == {"forager_0": 0.0, "forager_1": 0.0}
    assert env.goal_states["forager_0"].tolist() == own
    assert env.goal_states["forager_1"].tolist() == other
    # forager_0 walks to its own reward and is paid; forager_1's goal is untouched
    actions = path(env.layout, env.positions["forager_0"], own)
    for index, action in enumerate(actions):
        _, rewards, _, _, infos = env.step({"forager_0": action, "forager_1": STAY})
        assert rewards["forager_0"] == (1.0 if index == len(actions) - 1 else 0.0)
        assert rewards["forager_1"] == 0.0
    assert infos["forager_0"]["goals"] == 1 and infos["forager_1"]["goals"] == 0
    assert env.goal_rooms["forager_0"] in (0, 1)
    assert env.goal_rooms["forager_1"] == 0 and env.goal_states["forager_1"].tolist() == other


def test_shared_goal_pays_every_forager_entering_in_the_same_step():
    def condition(env):
        return env.goal_rooms["forager_0"] == 1

    _, env = seed_where(
        lambda: grid_foraging_v0.parallel_env(
            layout=THREE_PAIRS, n_agents=2, goal_mode="shared", reward_fraction=1.0
        ),
        condition,
    )
    assert env.goal_rooms == {"forager_0": 1, "forager_1": 1}
    assert env.goal_states["forager_0"].tolist() == env.goal_states["forager_1"].tolist() == [3, 4]
    for _ in range(2):  # to the doors, 2 and 5
        _, rewards, _, _, _ = env.step({"forager_0": RIGHT, "forager_1": LEFT})
        assert rewards == {"forager_0": 0.0, "forager_1": 0.0}
    _, rewards, _, _, infos = env.step({"forager_0": RIGHT, "forager_1": LEFT})
    assert env.positions == {"forager_0": 3, "forager_1": 4}
    assert rewards == {"forager_0": 1.0, "forager_1": 1.0}
    assert infos["forager_0"]["goals"] == infos["forager_1"]["goals"] == 1
    new_room = env.goal_rooms["forager_0"]
    assert new_room in (0, 2) and env.goal_rooms["forager_1"] == new_room
    assert infos["forager_0"]["goal_room"] == infos["forager_1"]["goal_room"] == new_room


def test_shared_goal_is_gone_for_everyone_once_collected():
    def condition(env):
        return env.goal_rooms["forager_0"] == 1

    _, env = seed_where(
        lambda: grid_foraging_v0.parallel_env(
            layout=THREE_PAIRS, n_agents=2, goal_mode="shared", reward_fraction=1.0
        ),
        condition,
    )
    for _ in range(2):
        env.step({"forager_0": RIGHT, "forager_1": LEFT})
    _, rewards, _, _, infos = env.step({"forager_0": RIGHT, "forager_1": STAY})  # only 0 enters
    assert rewards == {"forager_0": 1.0, "forager_1": 0.0}
    _, rewards, _, _, infos = env.step({"forager_0": STAY, "forager_1": LEFT})  # 1 enters late
    assert env.positions["forager_1"] == 4
    assert rewards == {"forager_0": 0.0, "forager_1": 0.0}
    assert infos["forager_0"]["goals"] == 1 and infos["forager_1"]["goals"] == 0


def test_three_foragers_on_one_rewarded_cell_are_all_paid_in_shared_mode():
    env = grid_foraging_v0.parallel_env(
        layout="S..", n_agents=3, goal_mode="shared", reward_fraction=1.0
    )
    env.reset(seed=0)
    assert set(env.positions.values()) == {0}  # foragers may share a cell
    _, rewards, _, _, infos = env.step(dict.fromkeys(env.agents, RIGHT))
    assert set(env.positions.values()) == {1}
    assert rewards == dict.fromkeys(env.agents, 1.0)
    assert [info["goals"] for info in infos.values()] == [1, 1, 1]


def test_start_cells_are_assigned_round_robin():
    env = grid_foraging_v0.parallel_env(layout=THREE_PAIRS, n_agents=5)
    env.reset(seed=0)
    assert list(env.positions.values()) == [0, 7, 0, 7, 0]
    no_start = grid_foraging_v0.parallel_env(layout="#..\n...", n_agents=2)
    no_start.reset(seed=0)
    assert list(no_start.positions.values()) == [0, 0]


# --------------------------------------------------------------------- global state
def test_state_holds_positions_and_rewarded_masks():
    env = grid_foraging_v0.parallel_env(layout=THREE_SQUARE_ROOMS, n_agents=2)
    env.reset(seed=0)
    env.step({"forager_0": DOWN, "forager_1": RIGHT})
    state = env.state().reshape(4, 14)
    assert env.state_space.shape == (4 * 14,) and env.state().dtype == np.float32
    assert np.flatnonzero(state[0]).tolist() == [6]
    assert np.flatnonzero(state[1]).tolist() == [1]
    assert np.flatnonzero(state[2]).tolist() == env.goal_states["forager_0"].tolist()
    assert np.flatnonzero(state[3]).tolist() == env.goal_states["forager_1"].tolist()
    shared = grid_foraging_v0.parallel_env(
        layout=THREE_SQUARE_ROOMS, n_agents=2, goal_mode="shared"
    )
    shared.reset(seed=0)
    assert shared.state().shape == ((2 + 1) * 14,)


# --------------------------------------------------------------------------- corridor
def test_corridor_moves_rewards_and_furthest():
    env = corridor_v0.parallel_env(n_states=5, n_agents=2, max_cycles=8)
    observations, infos = env.reset(seed=0)
    assert observations == {"forager_0": 0, "forager_1": 0}
    assert infos["forager_0"] == {"room": 0, "goal_room": -1, "goals": 0, "furthest": 0}
    script = [RIGHT, RIGHT, UP, DOWN, LEFT, RIGHT, RIGHT, RIGHT]
    expected_positions = [1, 2, 2, 2, 1, 2, 3, 4]
    expected_furthest = [1, 2, 2, 2, 2, 2, 3, 4]
    for step, action in enumerate(script):
        observations, rewards, terminations, truncations, infos = env.step(
            {"forager_0": action, "forager_1": LEFT}
        )
        assert observations["forager_0"] == expected_positions[step]
        assert observations["forager_1"] == 0
        assert infos["forager_0"]["furthest"] == expected_furthest[step]
        assert infos["forager_1"]["furthest"] == 0
        assert rewards == {"forager_0": 0.0, "forager_1": 0.0}
        assert terminations == {"forager_0": False, "forager_1": False}
        assert truncations == dict.fromkeys(["forager_0", "forager_1"], step == 7)
    assert env.agents == []
    with pytest.raises(ValueError, match="after the episode ended"):
        env.step({"forager_0": STAY, "forager_1": STAY})


def test_corridor_default_is_the_papers_200_states():
    env = corridor_v0.parallel_env()
    assert env.layout.n_states == 200 and env.max_cycles == 1000
    passive = env.passive_dynamics().toarray()
    assert passive[0, :2].tolist() == [0.5, 0.5]
    np.testing.assert_allclose(passive[100, 99:102], 1 / 3)
    assert passive[199, 198:].tolist() == [0.5, 0.5]


def test_truncation_happens_together_at_max_cycles():
    env = rooms_foraging_v0.parallel_env(n_rooms=2, room_size=3, n_agents=3, max_cycles=3)
    env.reset(seed=0)
    for step in range(3):
        assert env.agents == ["forager_0", "forager_1", "forager_2"]
        _, _, terminations, truncations, _ = env.step(dict.fromkeys(env.agents, STAY))
        assert not any(terminations.values())
        assert set(truncations.values()) == {step == 2}
    assert env.agents == []
    env.reset()
    assert env.agents == ["forager_0", "forager_1", "forager_2"]
