"""Tests of results files (CSV + manifest), summary statistics and plotting helpers."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mlmdp_marl.experiments.results import (
    MANIFEST_FILE,
    RESULTS_FILE,
    environment_info,
    make_manifest,
    read_results,
    to_json_value,
    write_results,
)
from mlmdp_marl.experiments.runner import FrozenParams
from mlmdp_marl.experiments.stats import (
    format_mean_sem,
    format_table,
    mean_sem,
    paired_comparison,
    paired_test,
    summarise,
)

ROWS = [
    {"experiment": "e", "condition": "shared", "seed": 1, "agent": "a0", "reward": 0.1},
    {"experiment": "e", "condition": "shared", "seed": 1, "agent": "a1", "reward": 1e-300,
     "done": True},
    {"experiment": "e", "condition": "independent", "seed": 2, "agent": "a0", "reward": np.nan,
     "done": False, "note": "a, \"quoted\"\nline"},
    {"experiment": "e", "condition": "independent", "seed": np.int64(3), "agent": "a1",
     "reward": -np.inf, "steps": np.int32(7), "score": 2},
    {"experiment": "e", "condition": "independent", "seed": 4, "agent": "a0", "reward": None,
     "score": 2.5},
]  # fmt: skip


def assert_rows_equal(actual, expected):
    assert len(actual) == len(expected)
    for got, want in zip(actual, expected, strict=True):
        for key, value in want.items():
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(got[key])
            else:
                assert got[key] == value and type(got[key]) is type(value), (key, got[key], value)


# --- results files -------------------------------------------------------------------------------


def test_results_round_trip_types_order_and_missing_values(tmp_path):
    manifest = make_manifest("e", {"n_agents": 2}, started_at=100.0, finished_at=112.5)
    write_results(tmp_path / "run", ROWS, manifest)
    rows, read_manifest = read_results(tmp_path / "run")

    header = (tmp_path / "run" / RESULTS_FILE).read_text().splitlines()[0]
    assert header == "experiment,condition,seed,agent,reward,done,note,steps,score"
    expected = [{key: row.get(key) for key in header.split(",")} for row in ROWS]
    expected[3]["seed"], expected[3]["steps"] = 3, 7  # numpy scalars come back as Python ints
    expected[3]["score"] = 2.0  # an int/float column is a float column
    assert_rows_equal(rows, expected)
    assert rows[0]["reward"] == 0.1 and rows[1]["reward"] == 1e-300  # floats are exact
    types = {column["name"]: column["type"] for column in read_manifest["columns"]}
    assert types == {"experiment": "str", "condition": "str", "seed": "int", "agent": "str",
                     "reward": "float", "done": "bool", "note": "str", "steps": "int",
                     "score": "float"}  # fmt: skip
    assert read_manifest["n_rows"] == len(ROWS)
    assert read_manifest["config"] == {"n_agents": 2}


def test_manifest_records_environment_times_and_command(tmp_path):
    manifest = make_manifest(
        "e", {"path": Path("maps/a.txt"), "params": FrozenParams({"k": 1})},
        started_at=1_700_000_000.0, finished_at=1_700_000_062.25, command=["mlmdp-marl", "toy"],
    )  # fmt: skip
    write_results(tmp_path, [{"x": 1}], manifest)
    written = json.loads((tmp_path / MANIFEST_FILE).read_text())
    assert written["experiment"] == "e"
    assert written["config"] == {"path": "maps/a.txt", "params": {"k": 1}}
    assert written["command"] == ["mlmdp-marl", "toy"]
    assert written["wall_time_seconds"] == 62.25
    assert written["started_at"] == "2023-11-14T22:13:20+00:00"
    assert written["finished_at"] == "2023-11-14T22:14:22+00:00"
    for package in ("numpy", "scipy", "pettingzoo", "gymnasium", "scikit-learn", "mlmdp-marl"):
        assert written["packages"][package], package
    assert written["packages"]["numpy"] == np.__version__
    assert written["python"].count(".") == 2 and written["platform"]


def test_a_minimal_manifest_is_completed_with_the_environment(tmp_path):
    write_results(tmp_path, [], {"experiment": "bare"})
    rows, manifest = read_results(tmp_path)
    assert rows == [] and manifest["n_rows"] == 0 and manifest["columns"] == []
    assert set(environment_info()) <= set(manifest)


def test_git_revision_is_recorded_when_in_a_checkout():
    repository = Path(__file__).resolve().parents[1]
    try:
        expected = subprocess.run(
            ["git", "-C", str(repository), "rev-parse", "HEAD"],
            capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        expected = None
    info = environment_info()
    assert info["git_revision"] == expected
    assert info["git_dirty"] in (True, False, None)


def test_write_results_replaces_atomically_and_leaves_no_temporary_files(tmp_path):
    write_results(tmp_path, [{"x": 1}], {"experiment": "e"})
    write_results(tmp_path, [{"x": 2}, {"x": 3}], {"experiment": "e"})
    assert sorted(path.name for path in tmp_path.iterdir()) == sorted([RESULTS_FILE, MANIFEST_FILE])
    assert read_results(tmp_path)[0] == [{"x": 2}, {"x": 3}]
    assert (tmp_path / RESULTS_FILE).stat().st_mode & 0o044  # ordinary, readable permissions


def test_a_bad_row_or_manifest_fails_before_writing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(TypeError, match=r"rows\[1\]\['v'\] must be None, bool, int, float or str"):
        write_results(out, [{"v": 1}, {"v": [1, 2]}], {"experiment": "e"})
    with pytest.raises(ValueError, match="experiment"):
        write_results(out, [{"v": 1}], {"config": {}})
    with pytest.raises(TypeError, match="manifest"):
        write_results(out, [{"v": 1}], {"experiment": "e", "config": {"f": object()}})
    with pytest.raises(TypeError, match="manifest must be a mapping"):
        write_results(out, [], ["experiment"])
    assert not out.exists()


def test_read_results_rejects_missing_truncated_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a results directory"):
        read_results(tmp_path / "nowhere")
    write_results(tmp_path, [{"x": 1}, {"x": 2}], {"experiment": "e"})
    results = tmp_path / RESULTS_FILE
    results.write_text("\n".join(results.read_text().splitlines()[:2]) + "\n")
    with pytest.raises(ValueError, match="truncated"):
        read_results(tmp_path)
    results.write_text("y\n1\n2\n")
    with pytest.raises(ValueError, match="do not match"):
        read_results(tmp_path)
    (tmp_path / MANIFEST_FILE).write_text('{"experiment": "e"}')
    with pytest.raises(ValueError, match="not an mlmdp-marl manifest"):
        read_results(tmp_path)


def test_to_json_value_converts_common_types():
    assert to_json_value({"a": (1, np.float64(2.5)), "b": {3, 1}, "c": np.arange(2)}) == {
        "a": [1, 2.5], "b": [1, 3], "c": [0, 1]
    }  # fmt: skip
    with pytest.raises(TypeError, match="cannot store a complex"):
        to_json_value({"z": 1j})


# --- statistics ----------------------------------------------------------------------------------


def test_mean_sem_by_hand():
    mean, sem = mean_sem([1, 2, 3, 4])
    assert mean == 2.5
    assert sem == pytest.approx(math.sqrt(5 / 3) / 2) and round(sem, 4) == 0.6455
    assert mean_sem([7.0])[0] == 7.0 and math.isnan(mean_sem([7.0])[1])
    with pytest.raises(ValueError, match="non-empty"):
        mean_sem([])


def test_summarise_groups_in_first_seen_order_and_averages_within_units():
    rows = [
        {"condition": "b", "seed": 1, "agent": 0, "v": 1.0},
        {"condition": "b", "seed": 1, "agent": 1, "v": 3.0},  # seed 1 averages to 2
        {"condition": "b", "seed": 2, "agent": 0, "v": 4.0},
        {"condition": "a", "seed": 1, "agent": 0, "v": 10.0},
        {"condition": "a", "seed": 2, "agent": 0, "v": None},  # missing: skipped
    ]
    by_unit = summarise(rows, by=["condition"], value="v", unit="seed")
    assert [entry["condition"] for entry in by_unit] == ["b", "a"]
    assert by_unit[0] == {"condition": "b", "n": 2, "mean": 3.0, "sem": 1.0}
    assert by_unit[1]["n"] == 1 and math.isnan(by_unit[1]["sem"])
    by_row = summarise(rows, by="condition", value="v")
    assert by_row[0]["n"] == 3 and by_row[0]["mean"] == pytest.approx(8 / 3)
    with pytest.raises(ValueError, match="no column 'round'"):
        summarise(rows, by=["round"], value="v")
    with pytest.raises(TypeError, match="must be a number"):
        summarise([{"c": 1, "v": "high"}], by=["c"], value="v")


def test_paired_test_by_hand():
    # Differences 1, 2, 3, 4: mean 2.5, s.e.m. sqrt(5/3)/2, t = 2.5 / s.e.m. = sqrt(15), df = 3.
    result = paired_test([2, 4, 6, 8], [1, 2, 3, 4])
    assert result.n_pairs == 4
    assert result.mean_difference == 2.5
    assert result.sem_difference == pytest.approx(0.6454972, abs=1e-7)
    assert result.ratio_of_means == 2.0
    assert result.t_statistic == pytest.approx(math.sqrt(15))
    # Student t with 3 d.o.f.: P(|T| > t) = 1 - (2/pi) (u / (1 + u^2) + atan u), u = t / sqrt(3).
    u = math.sqrt(5)
    assert result.t_pvalue == pytest.approx(1 - (2 / math.pi) * (u / 6 + math.atan(u)))
    # Wilcoxon: all four differences positive, W- = 0; exact two-sided p = 2 / 2**4.
    assert result.wilcoxon_statistic == 0.0
    assert result.wilcoxon_pvalue == pytest.approx(0.125)


def test_paired_test_degenerate_cases_give_nan_not_errors():
    equal = paired_test([1.0, 2.0], [1.0, 2.0])
    assert equal.mean_difference == 0.0 and math.isnan(equal.wilcoxon_pvalue)
    single = paired_test([3.0], [1.0])
    assert single.mean_difference == 2.0 and math.isnan(single.t_pvalue)
    assert math.isnan(paired_test([1.0, 2.0], [0.0, 0.0]).ratio_of_means)
    with pytest.raises(ValueError, match="one length"):
        paired_test([1, 2], [1])


def test_paired_comparison_pairs_runs_and_averages_agents():
    rows = []
    for seed, (base, treat) in enumerate([(1, 2), (2, 4), (3, 6), (4, 8)]):
        for agent, jitter in enumerate([-0.5, 0.5]):  # agents average to the values above
            rows.append(
                {"condition": "independent", "seed": seed, "agent": agent, "v": base + jitter}
            )
            rows.append({"condition": "shared", "seed": seed, "agent": agent, "v": treat + jitter})
    rows.append({"condition": "other", "seed": 0, "agent": 0, "v": 100.0})  # ignored
    result = paired_comparison(rows, value="v", baseline="independent", treatment="shared")
    assert result == paired_test([2, 4, 6, 8], [1, 2, 3, 4])
    with pytest.raises(ValueError, match="without a partner"):
        unmatched = [row for row in rows if (row["seed"], row["condition"]) != (3, "shared")]
        paired_comparison(unmatched, value="v", baseline="independent", treatment="shared")
    with pytest.raises(ValueError, match="no rows with condition='absent'"):
        paired_comparison(rows, value="v", baseline="absent", treatment="shared")


def test_format_table_is_fixed_width_with_numbers_right_aligned():
    rows = [{"condition": "shared", "n": 10, "mean": 2.5, "sem": 0.6454972},
            {"condition": "independent", "n": 9, "mean": 12.25, "sem": None}]  # fmt: skip
    table = format_table(rows, ["condition", "n", "mean", "sem"], formats={"mean": ".2f"})
    assert table.splitlines() == [
        "condition     n   mean     sem",
        "-----------  --  -----  ------",
        "shared       10   2.50  0.6455",
        "independent   9  12.25       -",
    ]
    assert format_mean_sem(2.5, 0.6454972) == "2.5 +/- 0.6455"


# --- plots ---------------------------------------------------------------------------------------


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def curve_rows():
    return [
        {"condition": condition, "seed": seed, "checkpoint": checkpoint,
         "reward": checkpoint * (1 + index) + seed}
        for index, condition in enumerate(["shared", "independent"])
        for seed in range(3)
        for checkpoint in (10, 20, 30)
    ]  # fmt: skip


def test_plot_curves_writes_png_and_pdf(tmp_path):
    pytest.importorskip("matplotlib")
    from mlmdp_marl.experiments.plots import plot_curves

    path = tmp_path / "fig" / "curves"
    paths = plot_curves(curve_rows(), "checkpoint", "reward", "condition", path,
                        unit="seed", formats=("png", "pdf"), title="reward")  # fmt: skip
    assert paths == [tmp_path / "fig" / "curves.png", tmp_path / "fig" / "curves.pdf"]
    assert paths[0].read_bytes()[:8] == PNG_MAGIC
    assert paths[1].read_bytes()[:5] == b"%PDF-"


def test_plot_bars_and_curves_without_hue(tmp_path):
    pytest.importorskip("matplotlib")
    from mlmdp_marl.experiments.plots import plot_bars, plot_curves

    final = [row for row in curve_rows() if row["checkpoint"] == 30]
    (bars,) = plot_bars(final, "condition", "reward", tmp_path / "bars.png", unit="seed")
    assert bars.read_bytes()[:8] == PNG_MAGIC
    (grouped,) = plot_bars(curve_rows(), "checkpoint", "reward", tmp_path / "grouped",
                           hue="condition", unit="seed")  # fmt: skip
    assert grouped.suffix == ".png"
    (single,) = plot_curves(final, "seed", "reward", None, tmp_path / "single")
    assert single.exists()
    with pytest.raises(ValueError, match="formats"):
        plot_curves(final, "seed", "reward", None, tmp_path / "x", formats=("gif",))
    with pytest.raises(ValueError, match="lacks values"):
        plot_bars(final, "condition", "reward", tmp_path / "y", order=["shared"])
    shutil.rmtree(tmp_path)
