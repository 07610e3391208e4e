"""PNG figures of the suite (matplotlib, Agg): bar charts and log-log scaling plots."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import FormatStrFormatter, NullFormatter  # noqa: E402

from .fit import PowerFit  # noqa: E402

#: Figure size, inches, and resolution, dots per inch.
FIGSIZE_IN = (6.4, 3.6)
DPI = 100


def bars(
    path: Path,
    labels: Sequence[str],
    series: dict[str, Sequence[float]],
    ylabel: str,
    title: str,
    errors: dict[str, Sequence[float]] | None = None,
    ylim: tuple[float, float] | None = None,
) -> Path:
    """Grouped bar chart: one group per label, one bar per series (optional error bars)."""
    fig, ax = plt.subplots(figsize=FIGSIZE_IN, dpi=DPI)
    x = np.arange(len(labels))
    width = 0.8 / max(len(series), 1)
    for k, (name, values) in enumerate(series.items()):
        err = None if errors is None else errors.get(name)
        ax.bar(x + (k - (len(series) - 1) / 2) * width, values, width, yerr=err, label=name)
    ax.set_xticks(x, labels, rotation=20 if max(map(len, labels), default=0) > 8 else 0)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if len(series) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def loglog(
    path: Path,
    curves: dict[str, tuple[Sequence[float], Sequence[float], PowerFit | None]],
    xlabel: str,
    title: str,
) -> Path:
    """Seconds per frame against size on log-log axes, each curve with its fitted power law."""
    fig, ax = plt.subplots(figsize=FIGSIZE_IN, dpi=DPI)
    for name, (x, y, fit) in curves.items():
        (line,) = ax.loglog(x, y, "o", label=name)
        if fit is not None:
            xs = np.geomspace(min(x), max(x), 20)
            ax.loglog(
                xs,
                fit.coefficient * xs**fit.exponent,
                "--",
                color=line.get_color(),
                label=f"fit: exponent {fit.exponent:.2f}",
            )
    sizes = sorted({float(v) for x, _, _ in curves.values() for v in x})
    ax.set_xticks(sizes, [f"{v:g}" for v in sizes])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
    ax.set_xlabel(xlabel)
    ax.set_ylabel("seconds per frame")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
