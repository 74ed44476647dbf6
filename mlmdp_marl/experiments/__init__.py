"""Experiment machinery: sweeps of seeds x conditions, tidy results, statistics, figures, the CLI.

A sweep in a few lines::

    from mlmdp_marl.experiments import (collect_rows, make_manifest, make_specs, run_sweep,
                                        spawn_seeds, write_results)

    specs = make_specs("forage", {"shared": {...}, "independent": {...}}, spawn_seeds(0, 10))
    rows = collect_rows(specs, run_sweep(job, specs, backend="process", jobs=4))
    write_results("results/forage", rows, make_manifest("forage", config, started_at=start))

``job`` is a module-level function ``job(spec) -> list[dict]`` that builds its generators from
``spec.seed``. The experiments themselves (``forage``, ``fig3``, ``fig4``) live in their own
modules and are reached through :mod:`mlmdp_marl.experiments.cli`.
"""

from __future__ import annotations

from mlmdp_marl.experiments._envs_check import require_envs
from mlmdp_marl.experiments.plots import plot_bars, plot_curves
from mlmdp_marl.experiments.results import (
    environment_info,
    make_manifest,
    read_results,
    write_results,
)
from mlmdp_marl.experiments.runner import (
    BACKENDS,
    FrozenParams,
    RunSpec,
    SweepError,
    collect_rows,
    default_jobs,
    make_specs,
    run_sweep,
    spawn_seeds,
)
from mlmdp_marl.experiments.stats import (
    PairedComparison,
    format_mean_sem,
    format_table,
    mean_sem,
    paired_comparison,
    paired_test,
    summarise,
)

require_envs()  # a clear ImportError if 'envs' is the unrelated PyPI package of that name

__all__ = [
    "BACKENDS",
    "FrozenParams",
    "PairedComparison",
    "RunSpec",
    "SweepError",
    "collect_rows",
    "default_jobs",
    "environment_info",
    "format_mean_sem",
    "format_table",
    "make_manifest",
    "make_specs",
    "mean_sem",
    "paired_comparison",
    "paired_test",
    "plot_bars",
    "plot_curves",
    "read_results",
    "run_sweep",
    "spawn_seeds",
    "summarise",
    "write_results",
]
