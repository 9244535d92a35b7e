"""Shared figure helpers for the paper's examples (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')

import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)


def new_figure(width_in: float = 6.4, height_in: float = 4.0, rows: int = 1, cols: int = 1,
               **subplot_kw):
    """Return (figure, axes) of a fresh figure of the given size in inches."""
    return plt.subplots(rows, cols, figsize=(width_in, height_in), constrained_layout=True,
                        **subplot_kw)


def save(figure, path: Path) -> Path:
    """Write the figure as PNG at 120 dpi, close it, and return the path."""
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
