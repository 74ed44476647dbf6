"""Tests of the ``mlmdp-marl`` command line: the toy sweep end to end, plotting, the registry."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest

from mlmdp_marl.experiments import cli
from mlmdp_marl.experiments.results import read_results

REPOSITORY = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_toy(out: Path, *options: str) -> list[dict]:
    status = cli.main(["toy", "--out", str(out), "--quick", "--no-progress", *options])
    assert status == 0
    return read_results(out)[0]


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_toy_writes_results_manifest_and_figures(tmp_path, capsys, backend):
    pytest.importorskip("matplotlib")
    out = tmp_path / backend
    rows = run_toy(out, "--backend", backend, "--runs", "3", "--seed", "5")

    # 3 runs x 2 conditions x 2 agents x 5 checkpoints, led by our first design's labels
    assert len(rows) == 3 * 2 * 2 * 5
    assert list(rows[0])[:5] == ["experiment", "condition", "seed", "agent", "checkpoint"]
    assert {row["condition"] for row in rows} == {"baseline", "boosted"}
    assert len({row["seed"] for row in rows}) == 3
    _, manifest = read_results(out)
    assert manifest["experiment"] == "toy"
    assert manifest["command"][:2] == ["mlmdp-marl", "toy"]
    assert manifest["sweep"]["backend"] == backend and manifest["sweep"]["root_seed"] == 5
    assert len(manifest["sweep"]["runs"]) == 6
    assert manifest["config"]["params"]["n_steps"] == 200
    for name in ("toy_reward_rate.png", "toy_total_reward.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    printed = capsys.readouterr().out
    assert "condition" in printed and "baseline" in printed and "wilcoxon_pvalue" in printed


def test_toy_rows_are_identical_across_backends(tmp_path):
    pytest.importorskip("matplotlib")
    serial = run_toy(tmp_path / "serial", "--backend", "serial")
    process = run_toy(tmp_path / "process", "--backend", "process", "--jobs", "2")
    assert serial == process
    assert run_toy(tmp_path / "other-seed", "--backend", "serial", "--seed", "1") != serial


def test_plot_redraws_figures_from_a_results_directory(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    run_toy(tmp_path / "run", "--backend", "serial")
    assert cli.main(["plot", str(tmp_path / "run"), "--out", str(tmp_path / "again"), "--pdf"]) == 0
    names = sorted(path.name for path in (tmp_path / "again").iterdir())
    assert names == ["toy_reward_rate.pdf", "toy_reward_rate.png",
                     "toy_total_reward.pdf", "toy_total_reward.png"]  # fmt: skip
    assert "wrote" in capsys.readouterr().out


def test_plot_of_a_directory_without_results_fails_clearly(tmp_path, capsys):
    assert cli.main(["plot", str(tmp_path)]) == 2
    assert "not a results directory" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (
            ["toy", "--backend", "dask"],
            "--backend: expected one of 'serial', 'process', 'ray'; got 'dask'",
        ),
        (["toy", "--runs", "0"], "expected a positive integer"),
        (["toy", "--jobs", "two"], "expected a positive integer"),
        (["toy", "--seed", "-1"], "expected a non-negative integer"),
        (["reproduce", "fig5"], "expected one of 'fig3', 'fig4'; got 'fig5'"),
        (
            ["teleport"],
            "COMMAND: expected one of 'forage', 'reproduce', 'toy', 'trace', 'plot'; "
            "got 'teleport'",
        ),
        ([], "required: COMMAND"),
    ],
    ids=["backend", "runs", "jobs", "seed", "figure", "command", "no-command"],
)
def test_usage_errors_exit_with_status_2(arguments, message, capsys):
    with pytest.raises(SystemExit) as caught:
        cli.main(arguments)
    assert caught.value.code == 2
    assert message in capsys.readouterr().err


def test_an_experiment_not_written_yet_fails_clearly(monkeypatch, capsys):
    monkeypatch.setitem(cli.EXPERIMENTS, "fig3", "mlmdp_marl.experiments._no_such_module")
    with pytest.raises(SystemExit) as caught:
        cli.main(["reproduce", "fig3", "--quick"])
    assert caught.value.code == 2
    assert "experiment 'fig3' is not available" in capsys.readouterr().err


def test_help_imports_no_experiment(monkeypatch, capsys):
    for name in ("forage", "fig3", "fig4"):
        monkeypatch.setitem(cli.EXPERIMENTS, name, "mlmdp_marl.experiments._no_such_module")
    with pytest.raises(SystemExit) as caught:
        cli.main(["--help"])
    assert caught.value.code == 0
    assert "reproduce" in capsys.readouterr().out


def test_registered_experiments_get_their_options_and_the_common_ones(monkeypatch, tmp_path):
    seen = {}

    def add_arguments(parser):
        parser.add_argument("--agents", type=int, default=4)

    def run(args):
        seen.update(vars(args))
        return 3

    module = types.ModuleType("fake_forage_for_cli_test")
    module.add_arguments, module.run = add_arguments, run
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli.EXPERIMENTS, "forage", module.__name__)

    status = cli.main(["forage", "--agents", "8", "--seeds", "6", "--out", str(tmp_path)])
    assert status == 3
    assert seen["agents"] == 8 and seen["runs"] == 6 and seen["seed"] == 0
    assert seen["out"] == tmp_path and seen["backend"] == "process" and seen["progress"] is True
    assert seen["experiment"] == "forage" and seen["command_line"][:2] == ["mlmdp-marl", "forage"]
    assert seen["quick"] is False and seen["layout"] is None and seen["jobs"] is None


def test_default_out_is_a_timestamped_results_directory(monkeypatch):
    seen = {}

    def run(args):
        seen["out"] = args.out
        return 0

    monkeypatch.setattr(cli, "load_experiment", lambda name: types.SimpleNamespace(run=run))
    assert cli.main(["reproduce", "fig4"]) == 0
    assert seen["out"].parent == Path("results") and seen["out"].name.startswith("fig4-")


def test_resolve_runs():
    args = types.SimpleNamespace(runs=None, quick=False)
    assert cli.resolve_runs(args, default=10, quick=2) == 10
    args.quick = True
    assert cli.resolve_runs(args, default=10, quick=2) == 2
    args.runs = 7
    assert cli.resolve_runs(args, default=10, quick=2) == 7


def test_python_dash_m_runs_the_same_cli():
    completed = subprocess.run(
        [sys.executable, "-m", "mlmdp_marl", "--version"],
        cwd=REPOSITORY, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.startswith("mlmdp-marl ")


# ----------------------------------------------------------------------------- provenance
def test_the_manifest_records_where_the_code_came_from(tmp_path):
    pytest.importorskip("matplotlib")
    run_toy(tmp_path / "run", "--backend", "serial")
    _, manifest = read_results(tmp_path / "run")
    source = manifest["source"]
    assert source["version"] == manifest["packages"]["mlmdp-marl"]
    assert len(source["files_sha256"]) == 64
    assert manifest["git_revision"] == source["revision"]
    assert source["revision_from"] in ("checkout", "vcs install", "install folder", None)


def _git(folder, *arguments):
    return subprocess.run(
        ["git", "-C", str(folder), *arguments], capture_output=True, text=True, check=True,
        env={"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
             "GIT_COMMITTER_EMAIL": "t@t", "HOME": str(folder), "PATH": os.environ["PATH"]},
    ).stdout.strip()  # fmt: skip


def test_a_non_editable_install_records_its_version_and_build_commit(tmp_path, monkeypatch):
    from mlmdp_marl.experiments import results

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    source = tmp_path / "source"  # the folder `pip install .` was run in: a git checkout
    (source / "mlmdp_marl").mkdir(parents=True)
    (source / "mlmdp_marl" / "core.py").write_text("x = 1\n")
    (source / "README.md").write_text("not a package file\n")
    _git(source, "init", "-q")
    _git(source, "add", ".")
    _git(source, "commit", "-q", "-m", "built from this")
    head = _git(source, "rev-parse", "HEAD")
    installed = tmp_path / "site" / "mlmdp_marl"  # what the install copied
    installed.mkdir(parents=True)
    (installed / "core.py").write_text("x = 1\n")
    monkeypatch.setattr(results, "_git_state", lambda: (None, None))  # not run from a checkout
    monkeypatch.setattr(
        results, "_package_files", lambda: {"mlmdp_marl/core.py": installed / "core.py"}
    )
    monkeypatch.setattr(
        results, "_direct_url", lambda: ("directory", source.resolve().as_uri(), None)
    )
    info = results.environment_info()
    assert info["git_revision"] == head and info["git_dirty"] is False
    assert info["source"]["revision_from"] == "install folder"
    assert info["source"]["install"] == "directory" and info["source"]["version"]

    (source / "mlmdp_marl" / "core.py").write_text("x = 2\n")  # the folder moved on
    _git(source, "commit", "-q", "-am", "later")
    info = results.environment_info()
    assert info["git_revision"] is None and info["source"]["revision_from"] is None
    assert info["source"]["files_sha256"]  # the code is still identified by its files

    monkeypatch.setattr(  # pip install git+URL@commit records the commit itself
        results, "_direct_url", lambda: ("vcs", "https://example.org/repo.git", "abc123")
    )
    info = results.environment_info()
    assert info["git_revision"] == "abc123" and info["source"]["revision_from"] == "vcs install"
