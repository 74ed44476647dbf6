"""Figures from tidy rows: learning curves with mean +- s.e.m. bands, and bar charts.

matplotlib (the ``experiments`` extra) is imported only when a figure is drawn. Figures are built
with the object-oriented API (``matplotlib.figure.Figure``, rendered by Agg), so no pyplot state or
display is involved and the user's interactive backend is left alone. Styling is fixed
(:data:`STYLE`, :data:`PALETTE`) so figures from different runs compare at a glance. Each helper
saves one file per requested format (PNG by default; add ``"pdf"`` for papers) and returns the
paths written.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mlmdp_marl.experiments.stats import summarise

__all__ = ["PALETTE", "STYLE", "plot_bars", "plot_curves"]

STYLE: dict[str, Any] = {
    "figure.figsize": (5.0, 3.5),
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "savefig.bbox": "tight",
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.5,
    "legend.frameon": False,
    "legend.fontsize": 8,
}
"""matplotlib rc parameters applied to every figure drawn here."""

PALETTE = (
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)  # fmt: skip
"""Line and bar colours, in the order hues are drawn (tab10, with red second for contrast)."""

FORMATS = ("png", "pdf", "svg")


def plot_curves(
    rows: Iterable[Mapping[str, Any]],
    x: str,
    y: str,
    hue: str | None,
    path: str | os.PathLike,
    *,
    unit: str | None = None,
    hue_order: Sequence[Any] | None = None,
    title: str | None = None,
    xlabel: str | None = None,
    ylabel: str | None = None,
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """Mean of ``y`` against ``x``, one line per value of ``hue``, with a +- s.e.m. band.

    Args:
        rows: tidy rows.
        x: the column on the horizontal axis (numeric, e.g. ``"checkpoint"``).
        y: the column averaged (e.g. ``"reward_rate"``).
        hue: the column whose values get one line each (e.g. ``"condition"``), or None.
        path: where to save; the suffix is replaced by each of ``formats``.
        unit: the column of independent runs (usually ``"seed"``); see
            :func:`mlmdp_marl.experiments.stats.summarise`.
        hue_order: the order of the lines; default the order first seen.
        title: the figure title.
        xlabel: the x-axis label (default: the column name).
        ylabel: the y-axis label (default: the column name).
        formats: file formats among ``"png"``, ``"pdf"``, ``"svg"``.

    Returns:
        The paths written.
    """
    rows = list(rows)
    by = [x] if hue is None else [hue, x]
    summary = summarise(rows, by=by, value=y, unit=unit)
    lines: dict[Any, list[dict]] = {}
    for entry in summary:
        lines.setdefault(None if hue is None else entry[hue], []).append(entry)
    order = _order(lines, hue_order, hue)

    matplotlib, Figure = _matplotlib()
    with matplotlib.rc_context(STYLE):
        figure = Figure()
        axes = figure.add_subplot()
        for position, name in enumerate(order):
            points = sorted(lines[name], key=lambda entry: entry[x])
            xs = [entry[x] for entry in points]
            means = [entry["mean"] for entry in points]
            sems = [0.0 if math.isnan(entry["sem"]) else entry["sem"] for entry in points]
            colour = PALETTE[position % len(PALETTE)]
            label = None if hue is None else str(name)
            axes.plot(xs, means, color=colour, label=label)
            axes.fill_between(
                xs,
                [m - s for m, s in zip(means, sems, strict=True)],
                [m + s for m, s in zip(means, sems, strict=True)],
                color=colour,
                alpha=0.2,
                linewidth=0,
            )
        _label(axes, title, xlabel or x, ylabel or y, legend=hue is not None)
        return _save(figure, path, formats)


def plot_bars(
    rows: Iterable[Mapping[str, Any]],
    x: str,
    y: str,
    path: str | os.PathLike,
    *,
    hue: str | None = None,
    unit: str | None = None,
    order: Sequence[Any] | None = None,
    hue_order: Sequence[Any] | None = None,
    title: str | None = None,
    xlabel: str | None = None,
    ylabel: str | None = None,
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """Bars of the mean of ``y`` per value of ``x`` (grouped by ``hue``), with s.e.m. error bars.

    Args:
        rows: tidy rows (select, e.g., the last checkpoint first).
        x: the column whose values are the bar positions (e.g. ``"condition"``).
        y: the column averaged.
        path: where to save; the suffix is replaced by each of ``formats``.
        hue: an optional column splitting each position into side-by-side bars.
        unit: the column of independent runs (usually ``"seed"``).
        order: the order of the positions.
        hue_order: the order of the bars within a position.
        title: the figure title.
        xlabel: the x-axis label (default: the column name).
        ylabel: the y-axis label (default: the column name).
        formats: file formats among ``"png"``, ``"pdf"``, ``"svg"``.

    Returns:
        The paths written.
    """
    rows = list(rows)
    by = [x] if hue is None else [x, hue]
    summary = summarise(rows, by=by, value=y, unit=unit)
    cells = {(entry[x], None if hue is None else entry[hue]): entry for entry in summary}
    positions = _order({key[0]: None for key in cells}, order, x)
    groups = _order({key[1]: None for key in cells}, hue_order, hue)
    width = 0.8 / len(groups)

    matplotlib, Figure = _matplotlib()
    with matplotlib.rc_context(STYLE):
        figure = Figure()
        axes = figure.add_subplot()
        for offset, group in enumerate(groups):
            xs, means, sems = [], [], []
            for position, name in enumerate(positions):
                entry = cells.get((name, group))
                if entry is None:
                    continue
                xs.append(position - 0.4 + width * (offset + 0.5))
                means.append(entry["mean"])
                sems.append(0.0 if math.isnan(entry["sem"]) else entry["sem"])
            axes.bar(
                xs,
                means,
                width=width * 0.9,
                yerr=sems,
                capsize=3,
                color=PALETTE[offset % len(PALETTE)],
                label=None if hue is None else str(group),
            )
        axes.set_xticks(range(len(positions)), [str(name) for name in positions])
        axes.grid(axis="x", visible=False)
        _label(axes, title, xlabel or x, ylabel or y, legend=hue is not None)
        return _save(figure, path, formats)


def _matplotlib():
    try:
        import matplotlib
        from matplotlib.figure import Figure
    except ImportError as error:
        raise ImportError(
            "plotting needs matplotlib; install the optional extra: "
            "pip install 'mlmdp-marl[experiments]'"
        ) from error
    return matplotlib, Figure


def _order(seen: Mapping[Any, Any], order: Sequence[Any] | None, column: str | None) -> list[Any]:
    if order is None:
        return list(seen)
    missing = [name for name in seen if name not in order]
    if missing:
        raise ValueError(f"order for column {column!r} lacks values present in the rows: {missing}")
    return [name for name in order if name in seen]


def _label(axes, title, xlabel, ylabel, *, legend: bool) -> None:
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    if title:
        axes.set_title(title)
    if legend:
        axes.legend()


def _save(figure, path: str | os.PathLike, formats: Sequence[str]) -> list[Path]:
    if isinstance(formats, str):
        formats = [formats]
    unknown = [name for name in formats if name not in FORMATS]
    if unknown or not formats:
        raise ValueError(f"formats must be a non-empty subset of {FORMATS}; got {list(formats)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for name in formats:
        target = path.with_suffix(f".{name}")
        metadata = {"CreationDate": None} if name == "pdf" else None  # reproducible PDF bytes
        figure.savefig(target, format=name, metadata=metadata)
        written.append(target)
    return written
