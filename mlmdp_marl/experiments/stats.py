"""Summary statistics of tidy rows: mean +- s.e.m. by group, paired comparisons, fixed-width tables.

The standard error of the mean is ``std(ddof=1) / sqrt(n)``; with one observation it is NaN.
When rows hold several observations per independent run (agents within a seed), pass
``unit="seed"``: values are first averaged within each unit, and the mean and s.e.m. are taken
over units, so the error bars count runs, not rows.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "PairedComparison",
    "format_mean_sem",
    "format_table",
    "mean_sem",
    "paired_comparison",
    "paired_test",
    "summarise",
]


def mean_sem(values: Iterable[float]) -> tuple[float, float]:
    """The mean and standard error of the mean (``std(ddof=1) / sqrt(n)``) of ``values``.

    Example: ``mean_sem([1, 2, 3, 4]) == (2.5, 0.6454...)``. One value gives ``(value, nan)``.

    Raises:
        ValueError: if ``values`` is empty or not one-dimensional.
    """
    array = np.asarray(list(values), dtype=np.float64)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"values must be a non-empty 1-D sequence; got shape {array.shape}")
    mean = float(np.mean(array))
    if array.size == 1:
        return mean, math.nan
    return mean, float(np.std(array, ddof=1) / math.sqrt(array.size))


def summarise(
    rows: Iterable[Mapping[str, Any]],
    by: Sequence[str],
    value: str,
    *,
    unit: str | None = None,
) -> list[dict[str, Any]]:
    """Mean and s.e.m. of ``value`` for each group of rows with equal ``by`` columns.

    Args:
        rows: tidy rows.
        by: the grouping columns, e.g. ``["condition", "checkpoint"]``; groups come out in the
            order first seen.
        value: the numeric column summarised; rows where it is None are skipped (NaN is kept
            and propagates).
        unit: the column naming independent runs (usually ``"seed"``): values are averaged within
            each unit first and ``n`` counts units. Default: every row is one observation.

    Returns:
        One dict per group: the ``by`` columns, then ``n``, ``mean`` and ``sem``.

    Raises:
        ValueError: a row lacks a ``by``, ``value`` or ``unit`` column.
        TypeError: a value is not a number.
    """
    by = _column_list(by, "by")
    groups: dict[tuple, dict[Any, list[float]]] = {}
    for index, row in enumerate(rows):
        number = _number(row, value, index)
        if number is None:
            continue
        key = tuple(_field(row, name, index) for name in by)
        unit_key = index if unit is None else _field(row, unit, index)
        groups.setdefault(key, {}).setdefault(unit_key, []).append(number)
    summary = []
    for key, units in groups.items():
        observations = [float(np.mean(values)) for values in units.values()]
        mean, sem = mean_sem(observations)
        summary.append(
            {**dict(zip(by, key, strict=True)), "n": len(observations), "mean": mean, "sem": sem}
        )
    return summary


@dataclass(frozen=True)
class PairedComparison:
    """A treatment against a baseline, paired by run.

    Attributes:
        n_pairs: the number of pairs.
        mean_difference: mean of ``treatment - baseline`` over pairs.
        sem_difference: its standard error.
        baseline_mean, treatment_mean: the means of each side.
        ratio_of_means: ``treatment_mean / baseline_mean`` (NaN if the baseline mean is 0).
        t_statistic, t_pvalue: paired t-test (``scipy.stats.ttest_rel``), two-sided.
        wilcoxon_statistic, wilcoxon_pvalue: Wilcoxon signed-rank test
            (``scipy.stats.wilcoxon``), two-sided; NaN when every difference is 0.
    """

    n_pairs: int
    mean_difference: float
    sem_difference: float
    baseline_mean: float
    treatment_mean: float
    ratio_of_means: float
    t_statistic: float
    t_pvalue: float
    wilcoxon_statistic: float
    wilcoxon_pvalue: float

    def as_row(self) -> dict[str, Any]:
        """The fields as a dict, for :func:`format_table` or a CSV."""
        return dict(self.__dict__)


def paired_test(treatment: Sequence[float], baseline: Sequence[float]) -> PairedComparison:
    """Compare paired samples: ``treatment[i]`` and ``baseline[i]`` come from the same run ``i``.

    Raises:
        ValueError: the samples differ in length or are empty.
    """
    from scipy import stats

    treatment = np.asarray(treatment, dtype=np.float64)
    baseline = np.asarray(baseline, dtype=np.float64)
    if treatment.ndim != 1 or treatment.shape != baseline.shape or treatment.size == 0:
        raise ValueError(
            "treatment and baseline must be non-empty 1-D samples of one length; "
            f"got shapes {treatment.shape} and {baseline.shape}"
        )
    differences = treatment - baseline
    mean_difference, sem_difference = mean_sem(differences)
    baseline_mean = float(np.mean(baseline))
    treatment_mean = float(np.mean(treatment))
    ratio = treatment_mean / baseline_mean if baseline_mean != 0 else math.nan
    t_statistic = t_pvalue = w_statistic = w_pvalue = math.nan
    if differences.size >= 2:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            result = stats.ttest_rel(treatment, baseline)
            t_statistic, t_pvalue = float(result.statistic), float(result.pvalue)
            if np.any(differences != 0):
                try:
                    result = stats.wilcoxon(differences)
                    w_statistic, w_pvalue = float(result.statistic), float(result.pvalue)
                except ValueError:
                    pass
    return PairedComparison(
        n_pairs=int(differences.size),
        mean_difference=mean_difference,
        sem_difference=sem_difference,
        baseline_mean=baseline_mean,
        treatment_mean=treatment_mean,
        ratio_of_means=ratio,
        t_statistic=t_statistic,
        t_pvalue=t_pvalue,
        wilcoxon_statistic=w_statistic,
        wilcoxon_pvalue=w_pvalue,
    )


def paired_comparison(
    rows: Iterable[Mapping[str, Any]],
    *,
    value: str,
    baseline: str,
    treatment: str,
    pair_by: Sequence[str] = ("seed",),
    condition: str = "condition",
) -> PairedComparison:
    """Compare two conditions of a sweep, pairing runs with equal ``pair_by`` columns.

    Rows of one pair and condition (for example the agents of one seed) are averaged first.
    Select the rows to compare beforehand (say, the last checkpoint).

    Args:
        rows: tidy rows.
        value: the numeric column compared.
        baseline: the value of the ``condition`` column of the baseline runs.
        treatment: the value of the ``condition`` column compared with it.
        pair_by: the columns identifying a pair; runs of one seed share a seed by construction.
        condition: the column holding the condition.

    Raises:
        ValueError: a condition has no rows, or some pairs lack one side (they are listed).
    """
    pair_by = _column_list(pair_by, "pair_by")
    sides: dict[str, dict[tuple, list[float]]] = {baseline: {}, treatment: {}}
    for index, row in enumerate(rows):
        name = _field(row, condition, index)
        if name not in sides:
            continue
        number = _number(row, value, index)
        if number is None:
            continue
        key = tuple(_field(row, column, index) for column in pair_by)
        sides[name].setdefault(key, []).append(number)
    for name, pairs in sides.items():
        if not pairs:
            raise ValueError(f"no rows with {condition}={name!r} and a {value!r} value")
    unmatched = set(sides[baseline]) ^ set(sides[treatment])
    if unmatched:
        raise ValueError(
            f"runs without a partner in the other condition ({', '.join(pair_by)}): "
            f"{sorted(unmatched, key=repr)[:10]}"
        )
    keys = list(sides[baseline])
    return paired_test(
        [float(np.mean(sides[treatment][key])) for key in keys],
        [float(np.mean(sides[baseline][key])) for key in keys],
    )


def format_mean_sem(mean: float, sem: float, *, digits: int = 4) -> str:
    """``"2.5 +/- 0.6455"``: a mean and its s.e.m. with ``digits`` significant digits."""
    return f"{mean:.{digits}g} +/- {sem:.{digits}g}"


def format_table(
    rows: Iterable[Mapping[str, Any]],
    columns: Sequence[str],
    *,
    formats: Mapping[str, str] | None = None,
    float_format: str = ".4g",
) -> str:
    """A fixed-width text table of ``columns`` of ``rows`` (numbers right-aligned).

    Args:
        rows: the rows, e.g. from :func:`summarise`.
        columns: the columns shown, in order; a row lacking one shows ``-``.
        formats: a format spec per column (e.g. ``{"mean": ".3f"}``).
        float_format: the format spec of other float cells.

    Returns:
        The table as one string: header, a rule of dashes, one line per row (no final newline).
    """
    columns = _column_list(columns, "columns")
    formats = dict(formats or {})
    cells = []
    numeric = [True] * len(columns)
    for row in rows:
        line = []
        for position, name in enumerate(columns):
            value = row.get(name)
            if isinstance(value, (np.bool_, np.integer, np.floating)):
                value = value.item()
            is_number = isinstance(value, numbers.Number) and not isinstance(value, bool)
            if value is not None and not is_number:
                numeric[position] = False
            line.append(_format_cell(value, formats.get(name), float_format))
        cells.append(line)
    widths = [max([len(name)] + [len(line[i]) for line in cells]) for i, name in enumerate(columns)]

    def render(line: Sequence[str]) -> str:
        parts = [
            text.rjust(width) if is_number else text.ljust(width)
            for text, width, is_number in zip(line, widths, numeric, strict=True)
        ]
        return "  ".join(parts).rstrip()

    lines = [render(columns), "  ".join("-" * width for width in widths)]
    lines += [render(line) for line in cells]
    return "\n".join(lines)


def _format_cell(value: Any, spec: str | None, float_format: str) -> str:
    if value is None:
        return "-"
    if spec is not None:
        return format(value, spec)
    if isinstance(value, float):
        return format(value, float_format)
    return str(value)


def _column_list(columns: Sequence[str] | str, name: str) -> list[str]:
    if isinstance(columns, str):
        return [columns]
    columns = list(columns)
    for column in columns:
        if not isinstance(column, str):
            raise TypeError(f"{name} must be column names (str); got {column!r}")
    return columns


def _field(row: Mapping[str, Any], name: str, index: int) -> Any:
    try:
        return row[name]
    except KeyError:
        raise ValueError(f"row {index} has no column {name!r}; it has {list(row)}") from None
    except TypeError:
        raise TypeError(f"row {index} must be a dict; got {type(row).__name__}") from None


def _number(row: Mapping[str, Any], name: str, index: int) -> float | None:
    value = _field(row, name, index)
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"row {index} column {name!r} must be a number; got {value!r}")
    return float(value)
