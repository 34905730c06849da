"""Shared plotting helpers for the studies: Agg backend, one place for figure style.

Every study figure goes through :func:`figure`, which selects the non-interactive Agg
backend (no display needed, safe in worker processes), and saves and closes the figure
even when the plotting code raises.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402  (after selecting the backend)

#: default resolution of saved figures (dots per inch)
DPI = 130


@contextlib.contextmanager
def figure(path: str | Path, nrows: int = 1, ncols: int = 1,
           figsize: tuple[float, float] = (7.5, 4.5), dpi: int = DPI,
           **kw: Any) -> Iterator[tuple[Any, Any]]:
    """Create a figure, yield ``(fig, axes)``, then save it to ``path`` and close it.

    Parameters
    ----------
    path : str or Path
        The PNG file to write (its folder must exist).
    nrows, ncols : int
        Subplot grid, as :func:`matplotlib.pyplot.subplots`.
    figsize : tuple of float
        Figure size (inch).
    dpi : int
        Resolution of the saved file (dots per inch).
    **kw
        Passed to :func:`matplotlib.pyplot.subplots`.

    Yields
    ------
    fig : matplotlib.figure.Figure
    axes : Axes or ndarray of Axes
    """
    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, **kw)
    try:
        yield fig, axes
        fig.tight_layout()
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)


def style_axes(ax: Any, xlabel: str, ylabel: str, title: str | None = None,
               legend: bool = True) -> None:
    """Label an axes (labels carry units), add a light grid and, if wanted, a legend.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes.
    xlabel, ylabel : str
        Axis labels, with units, e.g. ``"distance s (m)"``.
    title : str, optional
        Axes title.
    legend : bool
        Draw a legend if any artist has a label.
    """
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
