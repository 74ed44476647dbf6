"""The ``mlmdp-marl`` command line (also ``python -m mlmdp_marl``).

::

    mlmdp-marl forage [common options] [experiment options]
    mlmdp-marl reproduce fig3|fig4 [common options] [experiment options]
    mlmdp-marl toy [common options]            # a tiny demo sweep that exercises the machinery
    mlmdp-marl plot RESULTS_DIR [--out DIR] [--pdf]

Common options: ``--out DIR --runs N --seed S --jobs N --backend serial|process|ray --quick
--layout MAP --no-progress --pdf``.

Experiments are plugged in through :data:`EXPERIMENTS`, a literal dict from experiment name to
the module (or ``module:attribute``) that implements it. A module is imported only when its
command runs (or its ``--help`` is asked for), so a missing optional dependency of one experiment
never breaks another, and a command whose module does not exist yet fails with a clear message.
An experiment provides:

``add_arguments(parser: argparse.ArgumentParser) -> None`` (optional)
    Add the experiment's own options; the common options are already there.
``run(args: argparse.Namespace) -> int``
    Run it and return the exit status. ``args`` holds the common options (``out`` is a Path,
    ``runs`` may be None, meaning the experiment's default), ``progress`` (bool), ``experiment``
    (the registry name) and ``command_line``. :func:`record_sweep` does the common part: run
    the sweep on the chosen backend, write ``results.csv`` and ``manifest.json``.
``plot_results(rows: list[dict], manifest: dict, out_dir: Path, *, formats=("png",)) -> list[Path]``
    Draw the experiment's figures from its results (used by ``run`` and by ``mlmdp-marl plot``).

Usage errors never reach a worker: argparse types refuse bad numbers, :func:`main` checks the
common options (``--out`` is not an existing file, ``--layout`` names a layout or a readable
valid map) before the experiment runs, and an experiment raises :class:`UsageError` for the
rest (options that contradict each other, an environment that refuses its options) before its
sweep starts. Each prints one line, ``mlmdp-marl COMMAND: error: argument --X: expected ...;
got ...``, and exits with status 2. Without matplotlib (the ``experiments`` extra) the figures
are skipped with a note, and the table, ``results.csv`` and ``manifest.json`` are still written.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from mlmdp_marl.experiments.layouts import LAYOUT_NAMES
from mlmdp_marl.experiments.results import make_manifest, read_results, to_json_value, write_results
from mlmdp_marl.experiments.runner import (
    BACKENDS,
    RunSpec,
    collect_rows,
    make_specs,
    run_sweep,
    spawn_seeds,
)
from mlmdp_marl.experiments.stats import format_table, paired_comparison, summarise
from mlmdp_marl.online import SUBTASK_PARTITIONS, OnlineConfig

__all__ = [
    "EXPERIMENTS",
    "FIGURES",
    "UsageError",
    "UsageExit",
    "add_common_arguments",
    "build_parser",
    "draw_figures",
    "env_refused",
    "load_experiment",
    "main",
    "note",
    "positive_int",
    "record_sweep",
    "resolve_runs",
    "toy_job",
    "without_single_sem",
    "wrote",
]

EXPERIMENTS: dict[str, str] = {
    "forage": "mlmdp_marl.experiments.forage",
    "fig3": "mlmdp_marl.experiments.fig3",
    "fig4": "mlmdp_marl.experiments.fig4",
    "toy": "mlmdp_marl.experiments.cli:TOY",
}
"""Experiment name (``manifest["experiment"]``) -> ``"module"`` or ``"module:attribute"``."""

FIGURES = ("fig3", "fig4")
"""The experiments reached through ``mlmdp-marl reproduce``."""

PROGRAM = "mlmdp-marl"


class ExperimentUnavailable(LookupError):
    """The experiment's module is not there (not written yet, or not installed)."""


class UsageError(ValueError):
    """A bad command line found after parsing (raised by an experiment's ``run`` before its
    sweep starts): :func:`main` prints it as one line and exits with status 2. Its message
    names the argument, what was expected and what was given (``argument --steps: expected
    ...; got ...``)."""


class UsageExit(SystemExit):
    """The exit of a usage error: status 2 (``code``), the one-line message as its ``str``
    (already printed on stderr)."""

    def __init__(self, message: str) -> None:
        super().__init__(2)
        self.message = message

    def __str__(self) -> str:
        return self.message


_INVALID_CHOICE = re.compile(r"(argument [^:]+: )invalid choice: (.+) \(choose from (.+)\)")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line: ``PROG: error: MESSAGE (see PROG --help)``,
    exiting with status 2 (:class:`UsageExit`)."""

    def error(self, message: str):
        # argparse's "invalid choice: 'x' (choose from ...)" in the package's "expected ...;
        # got ..." form, as every other usage error
        found = _INVALID_CHOICE.fullmatch(message)
        if found:
            argument, given, choices = found.groups()
            message = f"{argument}expected one of {choices}; got {given}"
        line = f"{self.prog}: error: {message} (see {self.prog} --help)"
        print(line, file=sys.stderr)
        raise UsageExit(line)


def load_experiment(name: str) -> Any:
    """Import and return the object implementing experiment ``name`` (see the module docstring).

    Raises:
        ValueError: ``name`` is not in :data:`EXPERIMENTS`.
        ExperimentUnavailable: its module does not exist or lacks ``run``.
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"experiment must be one of {sorted(EXPERIMENTS)}; got {name!r}")
    module_name, _, attribute = EXPERIMENTS[name].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name is not None and (module_name + ".").startswith(error.name + "."):
            raise ExperimentUnavailable(
                f"experiment {name!r} is not available: module {module_name} does not exist yet"
            ) from None
        raise  # the module exists but one of its own imports is missing: show that
    experiment = getattr(module, attribute) if attribute else module
    if not callable(getattr(experiment, "run", None)):
        raise ExperimentUnavailable(
            f"experiment {name!r} is not available: {EXPERIMENTS[name]} defines no run(args)"
        )
    return experiment


# --- parser --------------------------------------------------------------------------------------


def int_at_least(minimum: int) -> Callable[[str], int]:
    """argparse type: an int >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {minimum}; got {text!r}"
            ) from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}; got {value}")
        return value

    parse.__name__ = f"int_at_least_{minimum}"
    return parse


def positive_int(text: str) -> int:
    """argparse type: an int >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {value}")
    return value


def add_rooms_argument(parser: argparse.ArgumentParser) -> None:
    """``--rooms N``: the corridor's rooms, for experiments that also take ``--layout``."""
    parser.add_argument(
        "--rooms",
        type=positive_int,
        default=None,
        metavar="N",
        help="rooms in the corridor of 5 x 5 rooms (default 20; not with --layout)",
    )


def add_partition_argument(parser: argparse.ArgumentParser) -> None:
    """``--subtask-partition RULE``: OnlineConfig.subtask_partition of the LMDP libraries."""
    parser.add_argument(
        "--subtask-partition",
        default=OnlineConfig().subtask_partition,
        choices=SUBTASK_PARTITIONS,
        help="how the LMDP libraries seed their subtask factors (OnlineConfig."
        f"subtask_partition; default {OnlineConfig().subtask_partition}): communities "
        "(layer-0 cells are the known map's communities, one subtask each), voronoi (on a "
        "partition of the known map into as many cells as subtasks), medoids (the same, "
        "seeds moved to medoids), none (on the birth blocks of discovery order)",
    )


def corridor_rooms(args: argparse.Namespace) -> int:
    """The rooms of the corridor ``args`` asks for (20 by default); a UsageError when
    ``--rooms`` comes with ``--layout``, whose map has rooms of its own."""
    if args.layout is not None and args.rooms is not None:
        raise UsageError(
            "argument --rooms: expected no --rooms with --layout (the layout has its own "
            f"rooms); got --rooms {args.rooms} --layout {args.layout}"
        )
    return 20 if args.rooms is None else args.rooms


def nonnegative_int(text: str) -> int:
    """argparse type: an int >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer; got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer; got {value}")
    return value


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options every experiment command takes."""
    group = parser.add_argument_group("common options")
    group.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="results directory (default: results/<experiment>-<UTC time>)",
    )
    group.add_argument(
        "--runs",
        "--seeds",
        dest="runs",
        type=positive_int,
        default=None,
        metavar="N",
        help="runs (seeds) per condition (default: the experiment's; fewer with --quick)",
    )
    group.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        metavar="S",
        help="root seed; run i uses SeedSequence(S).spawn(N)[i] (default: 0)",
    )
    group.add_argument(
        "--jobs",
        type=positive_int,
        default=None,
        metavar="N",
        help="parallel workers (default: min(2, CPUs); ray: all CPUs of a local instance)",
    )
    group.add_argument(
        "--backend",
        choices=BACKENDS,
        default="process",
        help="where runs execute (default: process; ray needs the 'distributed' extra, "
        "and uses the cluster at $RAY_ADDRESS if set)",
    )
    group.add_argument(
        "--quick", action="store_true", help="a small, fast version (CI, smoke tests)"
    )
    group.add_argument(
        "--layout",
        default=None,
        metavar="MAP",
        help="a grid layout instead of the corridor of rooms: a layout name ("
        + ", ".join(LAYOUT_NAMES)
        + ") or a text-map file ('#' wall, '.' floor, 'D' door, 'S' start, one line per row)",
    )
    group.add_argument(
        "--no-progress", dest="progress", action="store_false", help="do not show a progress bar"
    )
    group.add_argument("--pdf", action="store_true", help="also save figures as PDF")


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The top-level parser, and the subparser of each experiment (for its ``add_arguments``)."""
    import mlmdp_marl

    parser = _Parser(
        prog=PROGRAM,
        description="Hierarchical RL with multitask LMDPs: experiments, sweeps and figures.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {mlmdp_marl.__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    experiment_parsers: dict[str, argparse.ArgumentParser] = {}

    forage = commands.add_parser(
        "forage",
        help="foragers with a shared or independent task library",
        description="Foragers on a rooms or grid layout, sharing a task library or not.",
    )
    experiment_parsers["forage"] = forage

    reproduce = commands.add_parser(
        "reproduce",
        help="reproduce a figure of the paper",
        description="Reproduce a figure of the paper.",
    )
    figures = reproduce.add_subparsers(dest="figure", metavar="FIGURE", required=True)
    for name, text in (
        ("fig3", "the 1D corridor (Fig. 3)"),
        ("fig4", "corridor of rooms (Fig. 4)"),
    ):
        experiment_parsers[name] = figures.add_parser(
            name, help=text, description=f"Reproduce {text}."
        )

    experiment_parsers["toy"] = commands.add_parser(
        "toy",
        help="a tiny demo sweep (tests the machinery)",
        description="Bernoulli foragers in two conditions: a seconds-long sweep that exercises "
        "the runner, the results files and the figures.",
    )
    for subparser in experiment_parsers.values():
        add_common_arguments(subparser)

    commands.add_parser(
        "trace",
        help="trace one lone hierarchical forager: what its policy reads, per step window",
        description="Run one lone hierarchical forager and record, per step window, its room, "
        "the room layer's desirability, the composed weights, z along the corridor, the higher "
        "layer's transitions near it and where its policy points (mlmdp_marl.experiments.trace; "
        "mlmdp-marl trace --help for its options).",
        add_help=False,
    )
    plot = commands.add_parser(
        "plot",
        help="redraw the figures of a results directory",
        description="Redraw figures from results.csv and manifest.json, with the plot_results "
        "of the experiment named in the manifest.",
    )
    plot.add_argument("results_dir", type=Path, metavar="RESULTS_DIR")
    plot.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="where to save the figures (default: RESULTS_DIR)",
    )
    plot.add_argument("--pdf", action="store_true", help="also save figures as PDF")
    return parser, experiment_parsers


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the command and return its exit status.

    Usage errors (unknown option, bad value, unknown backend, an ``--out`` that is a file, a
    ``--layout`` that is neither a layout name nor a valid map file, options an experiment
    refuses with :class:`UsageError`) print one line and exit with status 2 (``SystemExit``),
    before any run starts.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["trace"]:  # its own options (mlmdp_marl.experiments.trace.main)
        from mlmdp_marl.experiments import trace

        return trace.main(argv[1:], prog=f"{PROGRAM} trace")
    parser, experiment_parsers = build_parser()
    name = _experiment_named(argv)
    experiment = None
    if name is not None:
        try:
            experiment = load_experiment(name)
        except ExperimentUnavailable as error:
            experiment_parsers[name].error(str(error))
        add_arguments = getattr(experiment, "add_arguments", None)
        if add_arguments is not None:
            add_arguments(experiment_parsers[name])
    args = parser.parse_args(argv)
    args.command_line = [PROGRAM, *argv]
    if args.command == "plot":
        return _plot(args)
    args.experiment = name
    subparser = experiment_parsers[name]
    try:
        _check_out(args.out)
        if args.layout is not None:
            _check_layout(args.layout)
    except UsageError as error:
        subparser.error(str(error))
    if args.out is None:
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
        args.out = Path("results") / f"{name}-{stamp}"
    args.figures = figures_available()
    if not args.figures:
        note(
            args,
            "matplotlib is not installed (the 'experiments' extra), so no figures are drawn; "
            "the table, results.csv and manifest.json are written as usual (pip install "
            f"'mlmdp-marl[experiments]', then {PROGRAM} plot RESULTS_DIR draws them)",
        )
    try:
        return int(experiment.run(args) or 0)
    except UsageError as error:
        subparser.error(str(error))


def _check_out(out: Path | None) -> None:
    """``--out`` must be a folder, or be creatable as one (no existing file on its path)."""
    if out is None:
        return
    for place in (out, *out.parents):
        if place.exists() or place.is_symlink():
            if not place.is_dir():
                what = "an existing file" if place == out else f"inside the file {str(place)!r}"
                raise UsageError(
                    f"argument --out: expected a results directory (new or existing); got "
                    f"{str(out)!r}, {what}"
                )
            if not os.access(place, os.W_OK | os.X_OK):
                raise UsageError(
                    f"argument --out: expected a directory that can be written; got "
                    f"{str(out)!r} ({str(place)!r} is not writable)"
                )
            return


def _check_layout(layout: str) -> None:
    from mlmdp_marl.experiments.layouts import resolve_layout

    try:
        resolve_layout(layout)
    except ValueError as error:
        raise UsageError(f"argument --layout: {error}") from None


def figures_available() -> bool:
    """True if matplotlib can be imported (the ``experiments`` extra)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def note(args: argparse.Namespace | None, text: str) -> None:
    """Print ``mlmdp-marl COMMAND: note: TEXT`` on stderr (something the user should know about
    a run that is still made)."""
    where = PROGRAM
    command = getattr(args, "command", None)
    if command:
        where += f" {command}"
        if command == "reproduce" and getattr(args, "experiment", None):
            where += f" {args.experiment}"
    print(f"{where}: note: {text}", file=sys.stderr)


def draw_figures(
    args: argparse.Namespace, plot_results: Callable[..., list[Path]], rows, manifest
) -> list[Path]:
    """The experiment's figures of ``rows`` in ``args.out``, or none without matplotlib (the
    note says so once, before the sweep)."""
    if not getattr(args, "figures", True):
        return []
    return plot_results(rows, manifest, args.out, formats=_formats(args))


def wrote(out: Path, paths: Sequence[Path], *, manifest: bool = True) -> str:
    """The closing line: ``wrote OUT/results.csv, OUT/manifest.json, figures...``."""
    files = [Path(out) / "results.csv"] + ([Path(out) / "manifest.json"] if manifest else [])
    return "wrote " + ", ".join(str(path) for path in [*files, *paths])


def env_refused(args: argparse.Namespace, error: Exception) -> str:
    """The :class:`UsageError` message of options the environment refuses (``error``)."""
    if getattr(args, "layout", None) is not None:
        return f"argument --layout: expected a layout the env accepts; got {args.layout}: {error}"
    return f"argument --agents/--rooms: expected options the env accepts; got {error}"


def single_run_note(args: argparse.Namespace, runs: int) -> bool:
    """With one run per condition, say that no s.e.m. or paired test is computed; True then."""
    if runs != 1:
        return False
    note(
        args,
        "one run per condition (--runs 1): the table shows means without a s.e.m. and no "
        "paired test is made; use --runs 2 or more to compare conditions",
    )
    return True


def _experiment_named(argv: Sequence[str]) -> str | None:
    """The experiment a command line asks for, found before parsing (to add its options)."""
    positionals = [token for token in argv if not token.startswith("-")]
    if not positionals:
        return None
    command = positionals[0]
    if command == "reproduce":
        index = argv.index("reproduce") + 1
        figure = argv[index] if index < len(argv) else None
        return figure if figure in FIGURES else None
    return command if command in ("forage", "toy") else None


def _plot(args: argparse.Namespace) -> int:
    try:
        _check_out(args.out)
    except UsageError as error:
        print(f"{PROGRAM} plot: error: {error}", file=sys.stderr)
        return 2
    try:
        rows, manifest = read_results(args.results_dir)
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROGRAM} plot: error: {error}", file=sys.stderr)
        return 2
    if not figures_available():
        print(
            f"{PROGRAM} plot: error: drawing figures needs matplotlib (the 'experiments' "
            "extra): pip install 'mlmdp-marl[experiments]'",
            file=sys.stderr,
        )
        return 2
    name = manifest.get("experiment")
    try:
        experiment = load_experiment(name)
    except (ValueError, ExperimentUnavailable) as error:
        print(f"{PROGRAM} plot: error: {error}", file=sys.stderr)
        return 2
    plot_results = getattr(experiment, "plot_results", None)
    if plot_results is None:
        print(
            f"{PROGRAM} plot: error: experiment {name!r} defines no plot_results", file=sys.stderr
        )
        return 2
    out = args.out or args.results_dir
    for path in plot_results(rows, manifest, Path(out), formats=_formats(args)):
        print(f"wrote {path}")
    return 0


# --- helpers for experiment modules --------------------------------------------------------------


def resolve_runs(args: argparse.Namespace, *, default: int, quick: int) -> int:
    """``--runs`` if given, else ``quick`` with ``--quick``, else ``default``."""
    if args.runs is not None:
        return args.runs
    return quick if args.quick else default


def figure_formats(args: argparse.Namespace) -> tuple[str, ...]:
    """The figure formats the command line asks for: PNG, plus PDF with ``--pdf``."""
    return _formats(args)


def _formats(args: argparse.Namespace) -> tuple[str, ...]:
    return ("png", "pdf") if getattr(args, "pdf", False) else ("png",)


def record_sweep(
    args: argparse.Namespace,
    job: Callable[[RunSpec], list[dict]],
    specs: Sequence[RunSpec],
    *,
    config: Mapping[str, Any],
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run a sweep as the common options say and write its results into ``args.out``.

    Runs ``job`` over ``specs`` on ``args.backend`` with ``args.jobs`` workers, flattens the
    results into tidy rows (each led by experiment, condition, seed), and writes ``results.csv``
    and ``manifest.json`` (with ``config``, and under ``"sweep"`` the backend, the root seed and
    every run's condition, seed and params).

    Returns:
        ``(rows, manifest)`` as written.
    """
    to_json_value(config)  # a config that cannot be recorded fails before the sweep, not after
    started = time.time()
    results = run_sweep(
        job,
        specs,
        backend=args.backend,
        jobs=args.jobs,
        progress=args.progress,
        desc=args.experiment,
    )
    rows = collect_rows(specs, results)
    manifest = make_manifest(args.experiment, config, started_at=started, command=args.command_line)
    manifest["sweep"] = {
        "backend": args.backend,
        "jobs": args.jobs,
        "root_seed": args.seed,
        "quick": args.quick,
        "runs": [
            {"condition": spec.condition, "seed": spec.seed, "params": spec.params.to_dict()}
            for spec in specs
        ],
    }
    write_results(args.out, rows, manifest)
    return rows, manifest


# --- the toy experiment --------------------------------------------------------------------------


def toy_job(spec: RunSpec) -> list[dict[str, Any]]:
    """One toy run: ``n_agents`` foragers find food with probability ``food_probability`` per step.

    Rows: one per agent x checkpoint, with the reward rate since the previous checkpoint and a
    small matrix product (``mixing``), so the BLAS path is part of the determinism tests.
    """
    rng = spec.rng()
    n_agents = spec.params["n_agents"]
    n_steps = spec.params["n_steps"]
    n_checkpoints = spec.params["n_checkpoints"]
    probability = spec.params["food_probability"]
    food = rng.random((n_agents, n_steps)) < probability
    weights = rng.standard_normal((n_agents, 16))
    mixing = weights @ weights.T @ weights
    edges = np.linspace(0, n_steps, n_checkpoints + 1).astype(int)
    rows = []
    for agent in range(n_agents):
        for start, stop in zip(edges[:-1], edges[1:], strict=True):
            rows.append(
                {
                    "agent": f"forager_{agent}",
                    "checkpoint": int(stop),
                    "reward_rate": float(food[agent, start:stop].mean()),
                    "total_reward": int(food[agent, :stop].sum()),
                    "mixing": float(mixing[agent].sum()),
                }
            )
    return rows


TOY_CONDITIONS = {"baseline": {"food_probability": 0.3}, "boosted": {"food_probability": 0.4}}


def _toy_run(args: argparse.Namespace) -> int:
    runs = resolve_runs(args, default=4, quick=2)
    params = {"n_agents": 2, "n_steps": 200 if args.quick else 2000, "n_checkpoints": 5}
    specs = make_specs("toy", TOY_CONDITIONS, spawn_seeds(args.seed, runs), params=params)
    config = {"conditions": TOY_CONDITIONS, "params": params, "n_runs": runs, "layout": args.layout}
    single = single_run_note(args, runs)
    rows, manifest = record_sweep(args, toy_job, specs, config=config)
    paths = draw_figures(args, _toy_plot_results, rows, manifest)

    last = max(row["checkpoint"] for row in rows)
    final = [row for row in rows if row["checkpoint"] == last]
    print(f"toy: {runs} runs x {len(TOY_CONDITIONS)} conditions, reward rate at step {last}")
    print(
        format_table(
            without_single_sem(
                summarise(final, by=["condition"], value="reward_rate", unit="seed")
            ),
            ["condition", "n", "mean", "sem"],
        )
    )
    if not single:
        comparison = paired_comparison(
            final, value="reward_rate", baseline="baseline", treatment="boosted"
        )
        print(
            format_table(
                [comparison.as_row()],
                [
                    "n_pairs",
                    "mean_difference",
                    "sem_difference",
                    "ratio_of_means",
                    "t_pvalue",
                    "wilcoxon_pvalue",
                ],
            )
        )
    print(wrote(args.out, paths))
    return 0


def without_single_sem(summary: list[dict]) -> list[dict]:
    """:func:`summarise` rows with the s.e.m. of a single run (nan) left out (``-``)."""
    return [dict(row, sem=None) if row.get("n", 0) < 2 else row for row in summary]


def _toy_plot_results(rows, manifest, out_dir, *, formats=("png",)) -> list[Path]:
    from mlmdp_marl.experiments.plots import plot_bars, plot_curves

    out_dir = Path(out_dir)
    paths = plot_curves(
        rows,
        "checkpoint",
        "reward_rate",
        "condition",
        out_dir / "toy_reward_rate",
        unit="seed",
        title="toy: reward rate",
        ylabel="reward per step",
        formats=formats,
    )
    last = max(row["checkpoint"] for row in rows)
    final = [row for row in rows if row["checkpoint"] == last]
    paths += plot_bars(
        final,
        "condition",
        "total_reward",
        out_dir / "toy_total_reward",
        unit="seed",
        title=f"toy: food found by step {last}",
        formats=formats,
    )
    return paths


TOY = SimpleNamespace(run=_toy_run, plot_results=_toy_plot_results, job=toy_job)
"""The toy experiment, registered as ``"toy"`` (an example of the experiment contract)."""
