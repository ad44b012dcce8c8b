"""The PNGs: the learning curve with both curves drawn across the plot, and the sweep plot
with one band and one mean line per configuration, each in its own colour."""

from __future__ import annotations

from pathlib import Path

from dojo_client import (
    BandCurve,
    EpisodeEvent,
    EvaluationEvent,
    plot_band_curves,
    plot_learning_curve,
)
from dojo_client.plot import BAND_ALPHA, EVAL_COLOR, MEAN_COLOR, RETURN_COLOR, SWEEP_COLORS

from helpers import PNG_SIGNATURE, blend, colour_columns


def _episodes(n: int) -> list[EpisodeEvent]:
    out = []
    returns: list[float] = []
    for i in range(1, n + 1):
        r = -1500.0 + 1300.0 * i / n + (50.0 if i % 2 else -50.0)
        returns.append(r)
        last = returns[-100:]
        out.append(
            EpisodeEvent(
                sequence=i, time=None, episode=i, total_steps=200 * i, episode_return=r,
                length=200, mean_100=sum(last) / len(last), best_return=max(returns),
                success=None, steps_per_sec=1e4, losses={},
            )
        )  # fmt: skip
    return out


def test_plot_draws_both_curves(tmp_path: Path) -> None:
    png = tmp_path / "curve.png"
    plot_learning_curve(_episodes(60), png, title="test")
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    for color in (RETURN_COLOR, MEAN_COLOR):
        pixels, columns = colour_columns(png, color)
        assert pixels > 300, (color, pixels)
        assert columns > 300, (
            color,
            columns,
        )  # of the ~650-pixel-wide axes; a legend sample spans ~30


def test_evaluations_are_drawn_as_markers_where_they_were_made(tmp_path: Path) -> None:
    evaluations = [
        EvaluationEvent(total_steps=s, episodes=5, mean_return=-1200.0 + 0.08 * s, std_return=80.0)
        for s in range(2000, 12_001, 2000)
    ]
    png = tmp_path / "evaluated.png"
    plot_learning_curve(_episodes(60), png, title="evaluated", evaluations=evaluations)
    pixels, columns = colour_columns(png, EVAL_COLOR)
    # Six markers with error bars (and the legend's sample): far fewer columns than a curve.
    assert pixels > 6 * 40, pixels
    assert 6 * 5 < columns < 200, columns
    plot_learning_curve(_episodes(60), png, title="not evaluated")
    assert colour_columns(png, EVAL_COLOR) == (0, 0)


def test_an_empty_plot_has_no_curve(tmp_path: Path) -> None:
    # The control for the test above: the same check finds nothing when nothing is drawn.
    png = tmp_path / "empty.png"
    plot_learning_curve([], png)
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    assert colour_columns(png, MEAN_COLOR) == (0, 0)
    assert colour_columns(png, RETURN_COLOR) == (0, 0)


def _band(label: str, base: float, width: float) -> BandCurve:
    steps = list(range(1000, 11_000, 1000))
    mean = [base + 40.0 * i for i in range(len(steps))]
    return BandCurve(label, steps, mean, [m - width for m in mean], [m + width for m in mean])


def test_band_plot_draws_one_band_and_line_per_curve(tmp_path: Path) -> None:
    png = tmp_path / "bands.png"
    # Apart, so no band covers another: each shows its own colour over the white axes.
    curves = [_band("c0", -1500.0, 80.0), _band("c1", -700.0, 80.0), _band("c2", 0.0, 0.0)]
    plot_band_curves(curves, png, title="sweep")
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    for i, color in enumerate(SWEEP_COLORS[:3]):
        line_columns = colour_columns(png, color)[1]
        assert line_columns > 300, (i, line_columns)  # the mean line spans the axes
        band_pixels, band_columns = colour_columns(png, blend(color, BAND_ALPHA), tolerance=1)
        if i < 2:
            assert band_pixels > 5000 and band_columns > 300, (i, band_pixels, band_columns)
        else:  # one seed: low == high, so no band, only the line
            assert band_columns < 60, (i, band_pixels, band_columns)  # the legend's sample
    assert colour_columns(png, SWEEP_COLORS[3])[0] == 0  # no fourth curve


def test_an_empty_band_plot_has_no_curve(tmp_path: Path) -> None:
    png = tmp_path / "empty.png"
    plot_band_curves([], png)
    for color in SWEEP_COLORS[:2]:
        assert colour_columns(png, color) == (0, 0)
        assert colour_columns(png, blend(color, BAND_ALPHA), tolerance=1) == (0, 0)
