"""Bad command lines through the installed ``mlmdp-marl`` entry point, in subprocesses.

Every case exits with status 2 and one line on stderr naming the argument, what was expected
and what was given, with no traceback, before any run: no results directory is created. The
runs that are made despite a missing piece (one run per condition, no matplotlib) say so in a
note and still write their results.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mlmdp_marl.experiments import forage
from mlmdp_marl.experiments.cli import main

BAD_MAP = "#####\n#S.X#\n#####\n"


def entry_point() -> str:
    """The installed ``mlmdp-marl`` script (next to this Python first, else on PATH)."""
    here = Path(sys.executable).parent / "mlmdp-marl"
    if here.is_file():
        return str(here)
    found = shutil.which("mlmdp-marl")
    if found is None:
        pytest.skip("the mlmdp-marl entry point is not installed")
    return found


def run_cli(*arguments: str, cwd: Path, env: dict | None = None, timeout: float = 300):
    return subprocess.run(
        [entry_point(), *arguments],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {}), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"},
    )


# (arguments, the argument named, what was expected, what was given)
CASES = {
    "forage-agents-0": (["forage", "--agents", "0"], "--agents", "a positive integer", "got 0"),
    "forage-agents-negative": (
        ["forage", "--agents", "-2"],
        "--agents",
        "a positive integer",
        "got -2",
    ),
    "forage-steps-negative": (
        ["forage", "--steps", "-5"],
        "--steps",
        "a positive integer",
        "got -5",
    ),
    "forage-steps-0": (["forage", "--steps", "0"], "--steps", "a positive integer", "got 0"),
    "forage-rooms-0": (["forage", "--rooms", "0"], "--rooms", "a positive integer", "got 0"),
    "forage-newcomer-negative": (
        ["forage", "--newcomer", "-1"],
        "--newcomer",
        "a positive integer",
        "got -1",
    ),
    "forage-newcomer-0": (
        ["forage", "--newcomer", "0"],
        "--newcomer",
        "a positive integer",
        "got 0",
    ),
    "forage-newcomer-after-the-run": (
        ["forage", "--newcomer", "500", "--steps", "300"],
        "--steps",
        "at least 5500",
        "got 300",
    ),
    "forage-newcomer-with-a-library": (
        ["forage", "--newcomer", "10", "--library", "independent"],
        "--library",
        "expected both with --newcomer",
        "got --library independent",
    ),
    "forage-layout-missing": (
        ["forage", "--layout", "missing-map.txt"],
        "--layout",
        "a map file or a layout name (four_rooms, rooms_grid_4x5)",
        "got 'missing-map.txt' (no such file)",
    ),
    "forage-layout-unknown-character": (
        ["forage", "--layout", "bad-map.txt"],
        "--layout",
        "expected a valid map",
        "got the map file 'bad-map.txt', which is not: unknown character 'X' at line 2, column 4",
    ),
    "forage-rooms-with-layout": (
        ["forage", "--rooms", "3", "--layout", "four_rooms"],
        "--rooms",
        "expected no --rooms with --layout",
        "got --rooms 3",
    ),
    "forage-unknown-partition": (
        ["forage", "--subtask-partition", "louvain"],
        "--subtask-partition",
        "one of 'none', 'voronoi', 'medoids', 'communities'",
        "got 'louvain'",
    ),
    "fig4-unknown-partition": (
        ["reproduce", "fig4", "--subtask-partition", "louvain"],
        "--subtask-partition",
        "one of 'none', 'voronoi', 'medoids', 'communities'",
        "got 'louvain'",
    ),
    "forage-map-library-birth-scope": (
        ["forage", "--library", "map", "--birth-scope", "forager"],
        "--birth-scope",
        "expected birth_scope 'visits' (or the default 'library') with --library map",
        "got 'forager'",
    ),
    "forage-out-is-a-file": (
        ["forage", "--out", "existing-file"],
        "--out",
        "a results directory",
        "got 'existing-file', an existing file",
    ),
    "forage-out-inside-a-file": (
        ["forage", "--out", "existing-file/results"],
        "--out",
        "a results directory",
        "inside the file 'existing-file'",
    ),
    "fig3-steps-below-10": (
        ["reproduce", "fig3", "--steps", "5"],
        "--steps",
        "an integer >= 10",
        "got 5",
    ),
    "fig3-states-1": (
        ["reproduce", "fig3", "--states", "1"],
        "--states",
        "an integer >= 2",
        "got 1",
    ),
    "fig3-unknown-form": (
        ["reproduce", "fig3", "--forms", "mixture,nope"],
        "--forms",
        "subset of mixture, weights",
        "got 'mixture,nope'",
    ),
    "fig3-unknown-condition": (
        ["reproduce", "fig3", "--conditions", "online,bogus"],
        "--conditions",
        "subset of passive, explore, hier, online",
        "got 'online,bogus'",
    ),
    "fig3-layout": (
        ["reproduce", "fig3", "--layout", "four_rooms"],
        "--layout",
        "expected none (fig3 runs on the 1D corridor",
        "got --layout four_rooms",
    ),
    "fig4-rooms-negative": (
        ["reproduce", "fig4", "--rooms", "-3"],
        "--rooms",
        "a positive integer",
        "got -3",
    ),
    "fig4-unknown-condition": (
        ["reproduce", "fig4", "--conditions", "nope"],
        "--conditions",
        "subset of hier-weights",
        "got 'nope'",
    ),
    "toy-out-is-a-file": (
        ["toy", "--out", "existing-file"],
        "--out",
        "a results directory",
        "an existing file",
    ),
    "plot-out-is-a-file": (
        ["plot", "no-results", "--out", "existing-file"],
        "--out",
        "a results directory",
        "an existing file",
    ),
}


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    """case -> (completed process, its folder): every case run once, two at a time."""
    root = tmp_path_factory.mktemp("cli-errors")

    def one(case):
        folder = root / case
        folder.mkdir()
        (folder / "existing-file").write_text("not a directory\n")
        (folder / "bad-map.txt").write_text(BAD_MAP)
        arguments = list(CASES[case][0])
        if "--out" not in arguments and arguments[0] != "plot":
            arguments += ["--out", "results"]
        if arguments[0] != "plot":
            arguments.append("--quick")
        before = sorted(path.name for path in folder.iterdir())
        completed = run_cli(*arguments, cwd=folder)
        return case, completed, folder, before

    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        return {case: rest for case, *rest in pool.map(one, sorted(CASES))}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bad_command_line_is_one_line_exit_2_and_changes_nothing(outcomes, case):
    arguments, argument, expected, received = CASES[case]
    completed, folder, before = outcomes[case]
    command = "mlmdp-marl " + (
        " ".join(arguments[:2]) if arguments[0] == "reproduce" else arguments[0]
    )
    assert completed.returncode == 2, completed.stderr
    assert completed.stdout == ""
    lines = completed.stderr.splitlines()
    assert len(lines) == 1, completed.stderr
    line = lines[0]
    assert "Traceback" not in line
    assert line.startswith(f"{command}: error: argument {argument}: "), line
    assert "expected " in line and "; got " in line, line
    assert expected in line.split(": ", 2)[2], line
    assert received in line.split("; got ", 1)[1] or received in line, line
    assert sorted(path.name for path in folder.iterdir()) == before  # no results written


def test_plot_of_a_missing_results_directory_is_one_line_exit_2(tmp_path):
    completed = run_cli("plot", "no-such-results", cwd=tmp_path)
    assert completed.returncode == 2
    assert completed.stderr.splitlines() == [
        "mlmdp-marl plot: error: not a results directory: no-such-results has no manifest.json"
    ]


# ----------------------------------------------------------------------------- runs with a note
SMALL_RUN = [
    "--quick",
    "--steps",
    "40",
    "--agents",
    "1",
    "--rooms",
    "2",
    "--no-sweeper",
    "--backend",
    "serial",
    "--no-progress",
]


def test_one_run_per_condition_says_so_and_prints_no_nan(tmp_path):
    completed = run_cli("forage", "--runs", "1", "--out", "out", *SMALL_RUN, cwd=tmp_path)
    assert completed.returncode == 0, completed.stderr
    assert "Traceback" not in completed.stderr
    assert "mlmdp-marl forage: note: one run per condition (--runs 1)" in completed.stderr
    assert "nan" not in completed.stdout and "+-" not in completed.stdout
    assert "wilcoxon_pvalue" not in completed.stdout  # no paired test of one pair
    assert (tmp_path / "out" / "results.csv").is_file()


def test_without_matplotlib_the_run_skips_the_figures_with_a_note(tmp_path):
    shadow = tmp_path / "no-matplotlib" / "matplotlib"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'matplotlib'\", name='matplotlib')\n"
    )
    env = {"PYTHONPATH": os.pathsep.join([str(shadow.parent), os.environ.get("PYTHONPATH", "")])}
    completed = run_cli("forage", "--runs", "2", "--out", "out", *SMALL_RUN, cwd=tmp_path, env=env)
    assert completed.returncode == 0, completed.stderr
    assert "Traceback" not in completed.stderr
    assert completed.stderr.splitlines() == [
        "mlmdp-marl forage: note: matplotlib is not installed (the 'experiments' extra), so no "
        "figures are drawn; the table, results.csv and manifest.json are written as usual (pip "
        "install 'mlmdp-marl[experiments]', then mlmdp-marl plot RESULTS_DIR draws them)"
    ]
    assert "online-shared" in completed.stdout and "n_pairs" in completed.stdout
    out = tmp_path / "out"
    assert sorted(path.name for path in out.iterdir()) == ["manifest.json", "results.csv"]
    assert json.loads((out / "manifest.json").read_text())["experiment"] == "forage"
    assert completed.stdout.rstrip().endswith("wrote out/results.csv, out/manifest.json")

    plotted = run_cli("plot", "out", cwd=tmp_path, env=env)  # plot cannot do without it
    assert plotted.returncode == 2
    assert plotted.stderr.splitlines() == [
        "mlmdp-marl plot: error: drawing figures needs matplotlib (the 'experiments' extra): "
        "pip install 'mlmdp-marl[experiments]'"
    ]


# ----------------------------------------------------------------------------- in process
class Stop(Exception):
    pass


def test_a_newcomer_run_lasts_its_join_step_and_window_and_says_so(monkeypatch, tmp_path, capsys):
    seen = {}

    def record_sweep(args, job, specs, *, config):
        seen.update(config)
        raise Stop

    monkeypatch.setattr(forage, "record_sweep", record_sweep)
    with pytest.raises(Stop):
        main(["forage", "--newcomer", "500", "--quick", "--out", str(tmp_path / "out")])
    assert seen["steps"] == 5500 and seen["newcomer_at"] == 500
    assert "mlmdp-marl forage: note: --newcomer 500: the runs last 5500 steps" in (
        capsys.readouterr().err
    )
    seen.clear()
    with pytest.raises(Stop):  # --steps above the window is honoured
        main(["forage", "--newcomer", "500", "--steps", "6000", "--out", str(tmp_path / "o")])
    assert seen["steps"] == 6000


def test_steps_are_honoured_not_replaced(monkeypatch, tmp_path):
    seen = {}

    def record_sweep(args, job, specs, *, config):
        seen.update(config)
        raise Stop

    monkeypatch.setattr(forage, "record_sweep", record_sweep)
    with pytest.raises(Stop):
        main(["forage", "--steps", "7", "--quick", "--out", str(tmp_path / "out")])
    assert seen["steps"] == 7


def test_play_foragers_refuses_bad_steps_and_checkpoints_before_running():
    from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers

    env = make_env(n_agents=1, max_cycles=100, n_rooms=2)
    foragers, libraries = make_foragers("random", env, 0)
    for steps, message in [
        (-5, r"steps must be an int >= 1; got -5"),
        (0, r"steps must be an int >= 1; got 0"),
        (2.5, r"steps must be an int >= 1; got 2.5"),
        (True, r"steps must be an int >= 1; got True"),
        (101, r"at most the env's max_cycles \(100\).*got 101 \(make the env with max_cycles"),
    ]:
        with pytest.raises(ValueError, match=message):
            play_foragers(env, foragers, libraries, seed=0, steps=steps, checkpoints=[1])
    with pytest.raises(
        ValueError, match=r"checkpoints must lie in 1 \.\. steps \(50\); got \[0, 60\]"
    ):
        play_foragers(env, foragers, libraries, seed=0, steps=50, checkpoints=[0, 10, 60])
    assert not env.agents  # never reset: nothing ran
    result = play_foragers(env, foragers, libraries, seed=0, steps=100, checkpoints=[50, 100])
    assert result.checkpoints == [50, 100]


def test_the_layout_names_and_their_maps():
    from envs.grid_foraging_v0 import FOUR_ROOMS
    from envs.layout import GridLayout
    from mlmdp_marl.experiments.layouts import LAYOUT_NAMES, layout_map, resolve_layout

    assert LAYOUT_NAMES == ("four_rooms", "rooms_grid_4x5")
    assert resolve_layout("four_rooms") == FOUR_ROOMS
    grid = GridLayout(resolve_layout("rooms_grid_4x5"))
    assert grid.n_states == 531 and grid.n_rooms == 20
    docs_map = Path(__file__).resolve().parents[1] / "docs" / "maps" / "rooms_grid_4x5.txt"
    assert GridLayout(docs_map.read_text()) == grid
    with pytest.raises(ValueError, match="layout name must be one of four_rooms, rooms_grid_4x5"):
        layout_map("five_rooms")
