"""What every report figure shares: matplotlib without a display, error bars from a CI, saving a figure."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.figure
import matplotlib.pyplot as plt

from pgnn.reporting.tables import Stat

DPI = 120


def save_figure(fig: matplotlib.figure.Figure, path: pathlib.Path) -> None:
    """Lay the figure out, write it to ``path`` as a PNG and close it."""
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def ci_error(stat: Stat | None) -> tuple[float, float]:
    """Distances from the mean down and up to the 95 % CI's bounds, for an error bar; 0 without a CI."""
    if stat is None or stat.mean is None or stat.ci is None:
        return 0.0, 0.0
    return stat.mean - stat.ci.low, stat.ci.high - stat.mean
