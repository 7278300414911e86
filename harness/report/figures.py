"""Matplotlib for the reports: the non-interactive backend, and figures saved into a run folder."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

__all__ = ["pyplot", "save_figure", "save_figures"]


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only: no display is needed or opened)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, dpi: int = 110) -> None:
    """Write ``fig`` to ``path`` (format from the suffix) and close it."""
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)


def save_figures(folder, figures: Mapping[str, object], dpi: int = 110) -> list[str]:
    """Every ``{file name: Figure}`` into ``folder``, each closed after; the names written."""
    for name, fig in figures.items():
        save_figure(fig, Path(folder) / name, dpi)
    return list(figures)
