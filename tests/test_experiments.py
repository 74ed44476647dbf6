"""End-to-end tests of the experiments: forage (the main job), fig3, fig4, and the backends."""

from __future__ import annotations

import os

import numpy as np
import pytest

from mlmdp_marl.experiments import cli
from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
from mlmdp_marl.experiments.fig4 import fig4_job
from mlmdp_marl.experiments.results import read_results
from mlmdp_marl.experiments.runner import RunSpec, run_sweep
from mlmdp_marl.online import OnlineConfig

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_forage_quick_writes_table_results_and_plot(tmp_path, capsys):
    out = tmp_path / "forage"
    status = cli.main(
        [
            "forage",
            "--quick",
            "--agents",
            "2",
            "--steps",
            "600",
            "--runs",
            "2",
            "--backend",
            "serial",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert status == 0
    rows, manifest = read_results(out)
    assert manifest["experiment"] == "forage"
    conditions = {row["condition"] for row in rows}
    assert conditions == {"online-shared", "online-independent", "sweeper"}
    final = [r for r in rows if r["checkpoint"] == 600]
    assert len(final) == 3 * 2 * 2  # conditions x seeds x foragers
    independent = [r for r in final if r["condition"] == "online-independent"]
    shared = [r for r in final if r["condition"] == "online-shared"]
    assert all(r["subtasks_borrowed"] == 0 for r in independent)  # nobody else to borrow from
    # with one library the two foragers' subtasks are born from either's experience
    assert sum(r["subtasks_created"] for r in shared) > 0
    sweeper = np.mean([r["goals"] for r in final if r["condition"] == "sweeper"])
    assert sweeper > np.mean([r["goals"] for r in independent])  # the upper reference
    printed = capsys.readouterr().out
    for word in ("goals", "first_goal", "subtasks_created", "subtasks_borrowed", "of_sweeper"):
        assert word in printed
    assert (out / "forage_goals.png").read_bytes()[:8] == PNG_MAGIC


def test_newcomer_counts_goals_only_after_joining():
    env = make_env(n_agents=3, max_cycles=900, n_rooms=4)
    foragers, libraries = make_foragers("online", env, 3, library="shared")
    newcomer = sorted(foragers)[-1]
    result = play_foragers(
        env, foragers, libraries, seed=3, steps=900, checkpoints=[300, 900], join_at={newcomer: 300}
    )
    assert result.goals_at[newcomer][0] == 0
    assert result.joined_at[newcomer] == 300
    assert libraries[newcomer] is libraries[sorted(foragers)[0]]
    fresh, fresh_libraries = make_foragers("online", env, 3, library="newcomer-fresh")
    assert fresh_libraries[newcomer] is not fresh_libraries[sorted(fresh)[0]]
    assert fresh_libraries[sorted(fresh)[0]] is fresh_libraries[sorted(fresh)[1]]


def test_shared_library_runs_do_not_depend_on_agent_dict_order():
    def run(reverse: bool):
        env = make_env(n_agents=3, max_cycles=400, n_rooms=4)
        foragers, libraries = make_foragers("online", env, 11, library="shared")
        order = sorted(foragers, reverse=reverse)
        foragers = {a: foragers[a] for a in order}
        libraries = {a: libraries[a] for a in order}
        result = play_foragers(env, foragers, libraries, seed=11, steps=400, checkpoints=[400])
        library = libraries[order[0]]
        return result.goals_at, result.distinct_states, library.seen_states.tolist()

    assert run(False) == run(True)


def _fig4_specs():
    params = {"steps": 600, "n_rooms": 4, "layout": None}
    return [
        RunSpec(
            "fig4",
            "hier-weights",
            seed,
            {**params, "kind": "online", "config": {"passive_weight": 0.0}},
        )
        for seed in (5, 6)
    ] + [RunSpec("fig4", "q_count", 5, {**params, "kind": "q_count", "config": {}})]


def test_fig4_job_is_bit_identical_on_serial_and_process_backends():
    specs = _fig4_specs()
    serial = run_sweep(fig4_job, specs, backend="serial", progress=False)
    process = run_sweep(fig4_job, specs, backend="process", jobs=2, progress=False)
    assert serial == process
    assert serial[0] != serial[1]  # another seed, another run


def test_fig4_job_is_bit_identical_on_a_local_ray_instance():
    if os.environ.get("CI"):
        import ray  # CI installs the distributed extra: a missing ray is a failure there
    else:
        ray = pytest.importorskip("ray")
    if ray.is_initialized() or os.environ.get("RAY_ADDRESS"):
        pytest.skip("uses its own local Ray instance")
    specs = _fig4_specs()[:2]
    serial = run_sweep(fig4_job, specs, backend="serial", progress=False)
    assert run_sweep(fig4_job, specs, backend="ray", jobs=2, progress=False) == serial


def test_fig3_quick_grows_subtasks_and_reaches_further_with_exploration(tmp_path):
    out = tmp_path / "fig3"
    status = cli.main(
        [
            "reproduce",
            "fig3",
            "--quick",
            "--runs",
            "2",
            "--steps",
            "200",
            "--forms",
            "weights",
            "--backend",
            "serial",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert status == 0
    rows, _ = read_results(out)
    for condition in ("passive-weights", "explore-weights", "hier-weights", "online-weights"):
        for seed in {r["seed"] for r in rows}:
            run = sorted(
                (r for r in rows if r["condition"] == condition and r["seed"] == seed),
                key=lambda r: r["checkpoint"],
            )
            furthest = [r["furthest"] for r in run]
            assert furthest == sorted(furthest)  # the furthest state never decreases
            assert run[-1]["subtasks_layer0"] == run[-1]["distinct"] // 4  # genesis k = 4
    for name in ("fig3a_furthest.png", "fig3c_subtasks.png", "fig3d_subtasks.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC


def test_online_config_round_trips_through_a_dict():
    config = OnlineConfig(genesis_factors=(4, 4, 4), mixture_basis=True, buffer_size=100)
    assert OnlineConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown OnlineConfig fields"):
        OnlineConfig.from_dict({"bogus": 1})


@pytest.mark.slow
def test_full_size_hierarchy_beats_matched_exploration_on_every_seed():
    """Fig. 4's central comparison at full size on three seeds (about 30 s on 2 idle cores)."""
    params = {"steps": 50_000, "n_rooms": 20, "layout": None}
    from mlmdp_marl.experiments.fig4 import TUNED_HIERARCHY

    specs = [
        RunSpec("fig4", name, seed, {**params, "kind": kind, "config": TUNED_HIERARCHY})
        for seed in (7, 8, 9)
        for name, kind in (("hier-weights", "online"), ("explore-matched", "explore"))
    ]
    results = run_sweep(fig4_job, specs, backend="process", jobs=2, progress=False)
    goals = {(s.condition, s.seed): r[-1]["goals"] for s, r in zip(specs, results, strict=True)}
    for seed in (7, 8, 9):
        # measured on the reported seeds: 269 +- 8 against 40 +- 2 (docs/RESULTS.md)
        assert goals[("hier-weights", seed)] > 2 * goals[("explore-matched", seed)]
        assert goals[("hier-weights", seed)] > 150
