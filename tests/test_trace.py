"""The tracing tool (issue 14): it does not change the run it traces, and "stuck" is testable."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from mlmdp_marl.experiments import trace as T
from mlmdp_marl.online import FactorPair, OnlineConfig, connected_support


def test_tracing_does_not_change_the_run(tmp_path) -> None:
    kwargs = {"n_rooms": 4, "seed": 7, "steps": 600, "window": 100}
    quiet = T.trace_run(snapshots=False, **kwargs)
    traced = T.trace_run(snapshots=True, **kwargs)
    assert traced.goal_steps == quiet.goal_steps
    assert np.array_equal(traced.state_per_step, quiet.state_per_step)
    assert len(traced.windows) == 6
    last = traced.windows[-1]
    for key in ("room_visits", "policy", "log_z_room_max", "log_weight_room_max", "log_u1"):
        assert key in last
    assert abs(sum(last["policy"]["controlled"]) - 1.0) < 1e-3
    paths = T.write_trace(traced, str(tmp_path))
    with open(paths["json"], encoding="utf-8") as handle:
        assert json.load(handle)["goals"] == traced.goals
    assert os.path.getsize(paths["windows"]) > 0
    T.plot_trace(traced, str(tmp_path / "trace.png"))


def test_stuck_windows_flag_a_run_that_stays_in_its_most_visited_rooms() -> None:
    rng = np.random.default_rng(0)
    n_rooms = 20
    roaming = rng.integers(0, n_rooms, size=20_000)
    assert not T.is_stuck(roaming, n_rooms, coverage_step=1_000)
    stuck = roaming.copy()
    stuck[:5_000] = np.arange(5_000) % n_rooms  # covers the map
    stuck[5_000:7_000] = 3  # room 3 becomes the most visited
    stuck[7_000:14_000] = 3 + (np.arange(7_000) % 2)  # then it stays in rooms 3-4
    windows = T.stuck_windows(stuck, n_rooms, coverage_step=5_000)
    assert windows and windows[0][0] == 10_001 and windows[0][1] > 0.8
    assert not T.is_stuck(stuck, n_rooms, coverage_step=None)  # never covered: not tested
    # a hub room that carries 2.5x its share all the time is not stuck
    hub = np.where(rng.random(20_000) < 0.125, 0, rng.integers(1, n_rooms, size=20_000))
    hub[:1_000] = np.arange(1_000) % n_rooms
    assert not T.is_stuck(hub, n_rooms, coverage_step=1_000, top_fraction=0.05)


def test_connected_support_cuts_a_column_to_one_place() -> None:
    import scipy.sparse as sp

    from mlmdp_marl.online import build_base_layer

    n = 30  # a chain of 30 states
    rows = np.r_[np.arange(n - 1), np.arange(1, n)]
    cols = np.r_[np.arange(1, n), np.arange(n - 1)]
    P = sp.csr_array((np.full(rows.size, 0.5), (rows, cols)), shape=(n, n))
    P = sp.csr_array(P.multiply(1.0 / P.sum(axis=1)[:, None]))
    model = build_base_layer(P, np.arange(n), OnlineConfig())
    D = np.full((n, 2), 0.01)
    D[0:5, 0] = 1.0  # subtask 0 lives at both ends: its peak at 0-4, a second lobe at 25-29
    D[25:30, 0] = 0.9
    D[5:25, 1] = 1.0
    cut = connected_support(FactorPair(D, np.ones((2, n))), model).subtask_factor
    assert np.all(cut[0:5, 0] > 0) and np.all(cut[25:30, 0] == 0)  # the far lobe is gone
    assert np.all(cut[0:8, 0] > 0) and np.all(cut[8:30, 0] == 0)  # the edge: 3 steps
    assert np.all(cut.sum(axis=1) > 0)  # every state keeps a subtask


def test_the_trace_command_writes_its_files_and_refuses_bad_input(tmp_path, capsys) -> None:
    from mlmdp_marl.experiments.cli import main

    out = tmp_path / "trace"
    assert (
        main(["trace", "--rooms", "3", "--steps", "400", "--window", "200", "--out", str(out)]) == 0
    )
    for name in ("trace.json", "windows.csv", "steps.csv", "trace.png"):
        assert (out / name).is_file()
    with pytest.raises(SystemExit) as stop:
        main(["trace", "--steps", "-5", "--out", str(out)])
    assert stop.value.code == 2
    assert "--steps: expected a positive integer; got -5" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--layout", "no-such-map.txt"], "--layout: expected a map file; got 'no-such-map.txt'"),
        (["--settings", "{not json"], "--settings: expected JSON; got '{not json'"),
        (["--seed", "-1"], "--seed: expected a non-negative integer; got -1"),
    ],
)
def test_the_trace_command_refuses_bad_options_in_one_line(tmp_path, capsys, extra, message):
    from mlmdp_marl.experiments.cli import main

    out = tmp_path / "trace"
    with pytest.raises(SystemExit) as stop:
        main(["trace", "--steps", "100", "--out", str(out), *extra])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()  # nothing written


def test_the_trace_command_refuses_an_out_that_is_a_file(tmp_path, capsys):
    from mlmdp_marl.experiments.cli import main

    taken = tmp_path / "taken"
    taken.write_text("x")
    with pytest.raises(SystemExit) as stop:
        main(["trace", "--steps", "100", "--out", str(taken)])
    assert stop.value.code == 2
    assert "--out: expected a directory" in capsys.readouterr().err
    assert taken.read_text() == "x"
