"""The plots: one job's learning curve, and a sweep's mean evaluation curves with bands.

Both write a PNG with matplotlib (imported only when a plot is drawn, on the file-only Agg
backend). The colours are constants so tests can find the drawn curves among the pixels.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Sequence

from .types import EpisodeEvent, EvaluationEvent

#: Line colours of the learning curve, and of its evaluation markers.
RETURN_COLOR = "#1f77b4"
MEAN_COLOR = "#d62728"
EVAL_COLOR = "#2ca02c"
#: One colour per sweep configuration, in order (matplotlib's tab10), repeating past ten.
SWEEP_COLORS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)  # fmt: skip
#: Opacity of a sweep configuration's band, drawn under every mean line.
BAND_ALPHA = 0.2


@dataclass(frozen=True)
class BandCurve:
    """A mean curve with a band around it: `low[i] <= mean[i] <= high[i]` at `steps[i]`."""

    label: str
    steps: Sequence[int]
    mean: Sequence[float]
    low: Sequence[float]
    high: Sequence[float]


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or an ImportError saying what to install."""
    try:
        import matplotlib

        matplotlib.use("Agg")  # files only; never needs a display
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("plotting needs matplotlib: pip install matplotlib") from None
    return plt


def require_matplotlib() -> None:
    """Raises the ImportError saying what to install when matplotlib is missing, before a long
    run whose end is a plot."""
    _pyplot()


def _save(
    plt: Any, fig: Any, ax: Any, path: str | os.PathLike[str], title: str, legend: str | None
) -> None:
    """Labels the axes (return against environment steps), puts the legend at `legend` (a
    matplotlib location; None: no legend), writes the PNG and closes the figure."""
    try:
        ax.set_xlabel("environment steps")
        ax.set_ylabel("return")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if legend:
            ax.legend(loc=legend)
        fig.tight_layout()
        fig.savefig(os.fspath(path), format="png")
    finally:
        plt.close(fig)


def plot_learning_curve(
    episodes: Sequence[EpisodeEvent],
    path: str | os.PathLike[str],
    title: str = "",
    evaluations: Sequence[EvaluationEvent] = (),
) -> None:
    """Writes a PNG of the curve to `path`: each episode's return (thin, blue), the mean of
    the last 100 (thick, red) and each evaluation's mean return with its std as an error bar
    (green markers) against total environment steps. Needs matplotlib.
    """
    plt = _pyplot()
    steps = [e.total_steps for e in episodes]
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    ax.plot(
        steps,
        [e.episode_return for e in episodes],
        color=RETURN_COLOR,
        linewidth=1.0,
        label="episode return",
    )
    ax.plot(
        steps, [e.mean_100 for e in episodes], color=MEAN_COLOR, linewidth=2.5,
        label="mean of last 100",
    )  # fmt: skip
    if evaluations:
        ax.errorbar(
            [e.total_steps for e in evaluations],
            [e.mean_return for e in evaluations],
            yerr=[e.std_return for e in evaluations],
            color=EVAL_COLOR, fmt="o", markersize=6, capsize=4, linewidth=1.5,
            label="evaluation (mean +- std)", zorder=3,
        )  # fmt: skip
    drawn = bool(episodes or evaluations)
    _save(plt, fig, ax, path, title or "learning curve", "lower right" if drawn else None)


def plot_band_curves(
    curves: Sequence[BandCurve], path: str | os.PathLike[str], title: str = ""
) -> None:
    """Writes a PNG to `path` with one colour per curve (`SWEEP_COLORS` in order): its band,
    filled at `BAND_ALPHA`, under every curve's mean line. Needs matplotlib.

    `dojo_client.sweep` draws a sweep's evaluation curves with it: the mean over seeds,
    banded from the lowest to the highest seed.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for i, curve in enumerate(curves):
        color = SWEEP_COLORS[i % len(SWEEP_COLORS)]
        ax.fill_between(
            curve.steps, curve.low, curve.high, color=color, alpha=BAND_ALPHA, linewidth=0,
            zorder=1,
        )  # fmt: skip
        ax.plot(curve.steps, curve.mean, color=color, linewidth=2.0, label=curve.label, zorder=2)
    _save(plt, fig, ax, path, title or "mean evaluation return", "best" if curves else None)
