"""Desirability heatmaps of discovered subtasks over a grid layout (like Earle et al. 2018 and
the paper's Fig. 3d).

matplotlib is an optional extra; it is imported inside :func:`plot_subtasks` only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mlmdp_marl.hierarchy import Hierarchy
from mlmdp_marl.nmf import SubtaskFactors

__all__ = ["plot_subtasks", "subtask_images"]


def subtask_images(
    source: object, cells: object, layout_shape: tuple[int, int] | None = None
) -> np.ndarray:
    """One image per subtask: its desirability profile placed on the layout (NaN off the floor).

    Args:
        source: a :class:`Hierarchy` (its base layer's NMF factors D, else its access matrix),
            :class:`SubtaskFactors`, or an array D of shape (n_rows, n_subtasks).
        cells: (row, col) of every base-layer state, shape (n_states, 2) (e.g. from
            :func:`mlmdp_marl.gridworld.grid_lmdp`); for a Hierarchy, only its interior states'
            cells are used. For an array D, shape (n_rows, 2).
        layout_shape: (n_rows, n_cols) of the map; default the extent of ``cells``.

    Returns:
        array of shape (n_subtasks, n_rows, n_cols).
    """
    cells = np.asarray(cells, dtype=np.int64)
    if cells.ndim != 2 or cells.shape[1] != 2:
        raise ValueError(f"cells must have shape (n_states, 2); got {cells.shape}")
    if isinstance(source, Hierarchy):
        base = source.layers[0]
        if base.n_subtasks == 0:
            raise ValueError("the hierarchy's base layer has no subtasks to plot")
        if cells.shape[0] != base.lmdp.n_states:
            raise ValueError(
                f"cells must have one row per base state ({base.lmdp.n_states}); "
                f"got {cells.shape[0]}"
            )
        factors = base.subtask_factors
        D = factors.subtask_desirability if factors is not None else base.access_matrix
        cells = cells[base.lmdp.interior_states]
    elif isinstance(source, SubtaskFactors):
        D = source.subtask_desirability
    else:
        D = np.asarray(source, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != cells.shape[0]:
        raise ValueError(
            f"the factors have {D.shape[0] if D.ndim == 2 else D.shape} rows but cells has "
            f"{cells.shape[0]}"
        )
    shape = tuple(layout_shape) if layout_shape is not None else tuple(cells.max(axis=0) + 1)
    images = np.full((D.shape[1],) + shape, np.nan)
    images[:, cells[:, 0], cells[:, 1]] = D.T
    return images


def plot_subtasks(
    source: object,
    cells: object,
    path: str | Path | None = None,
    *,
    layout_shape: tuple[int, int] | None = None,
    n_columns: int | None = None,
    log_scale: bool = False,
    title: str | None = None,
):
    """Desirability heatmaps of the discovered subtasks, one panel per subtask.

    Example::

        lmdp, cells = grid_lmdp(FOUR_ROOMS_MAP, goal_cells=[(11, 11)])
        hierarchy = build_hierarchy(lmdp, [4])
        plot_subtasks(hierarchy, cells, "subtasks.png")

    Args:
        source: see :func:`subtask_images`.
        cells: see :func:`subtask_images`.
        layout_shape: see :func:`subtask_images`.
        path: where to save the figure (PNG, PDF, ...); None returns it unsaved.
        n_columns: panels per row (default: all in one row up to 5, else 5; use 1 for long
            corridors).
        log_scale: colour by log10 of the desirability.
        title: figure title.

    Returns:
        the ``matplotlib.figure.Figure``.
    """
    try:
        from matplotlib.figure import Figure
    except ImportError as error:  # pragma: no cover - optional extra
        raise ImportError(
            "plot_subtasks needs matplotlib: pip install 'mlmdp-marl[experiments]'"
        ) from error
    images = subtask_images(source, cells, layout_shape)
    if log_scale:
        with np.errstate(divide="ignore"):
            images = np.log10(images)
    k = images.shape[0]
    columns = n_columns or min(k, 5)
    rows = int(np.ceil(k / columns))
    height, width = images.shape[1:]
    aspect = width / height
    panel_width = min(2.5 * aspect, 12.0)
    panel_height = panel_width / aspect + 0.5
    figure = Figure(figsize=(columns * (panel_width + 0.6), rows * panel_height))
    axes = figure.subplots(rows, columns, squeeze=False)
    for index, axis in enumerate(axes.ravel()):
        axis.set_axis_off()
        if index >= k:
            continue
        shown = axis.imshow(images[index], cmap="viridis", interpolation="nearest")
        axis.set_title(f"subtask {index}", fontsize=8)
        figure.colorbar(shown, ax=axis, shrink=0.7)
    if title:
        figure.suptitle(title)
    if path is not None:
        figure.savefig(path, dpi=120, bbox_inches="tight")
    return figure
