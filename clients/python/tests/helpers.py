"""Shared test helpers: job configs and PNG inspection."""

from __future__ import annotations

from pathlib import Path

from dojo_client import Client, Job

#: A small SAC config that trains 2000 Pendulum steps in well under a second.
SMALL_SAC = {"net_arch": [64, 64], "batch_size": 64, "learning_starts": 500}
#: Smaller still, for sweeps of several jobs of a few thousand steps.
TINY_SAC = {"net_arch": [32, 32], "batch_size": 64, "learning_starts": 500}
#: Server memory limit in the tests: default buffers (34 MB) fit, a 10^8 buffer does not.
MEMORY_LIMIT_MB = 512
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def long_job(client: Client, **labels: str) -> Job:
    """A job that trains far longer than any test runs (stop it when done)."""
    return client.start_job(
        "sac",
        "Pendulum-v1",
        10_000_000,
        hyperparams={"net_arch": [16, 16], "batch_size": 16, "learning_starts": 100},
        labels=labels or {"kind": "long"},
        checkpoint_every_steps=1000,
    )


def hex_rgb(color: str) -> tuple[int, int, int]:
    """(r, g, b) of "#rrggbb"."""
    return int(color[1:3], 16), int(color[3:5], 16), int(color[5:7], 16)


RGB = tuple[int, int, int]


def blend(color: str | RGB, alpha: float, over: str | RGB = "#ffffff") -> RGB:
    """The colour `color` painted at opacity `alpha` over `over` (white: the empty axes)."""
    top = hex_rgb(color) if isinstance(color, str) else color
    bottom = hex_rgb(over) if isinstance(over, str) else over
    r, g, b = (round(alpha * t + (1 - alpha) * u) for t, u in zip(top, bottom, strict=True))
    return r, g, b


def colour_columns(png: Path, color: str | RGB, tolerance: int = 0) -> tuple[int, int]:
    """How many pixels of `color` (each channel within `tolerance`) the PNG has, and how many
    image columns hold one.

    A drawn curve spans most columns; a legend sample spans only a few.
    """
    import matplotlib.image as mpimg
    import numpy as np

    assert png.read_bytes()[:8] == PNG_SIGNATURE, f"{png} is not a PNG"
    pixels = mpimg.imread(str(png))  # floats in [0, 1], shape (h, w, 3 or 4)
    rgb = np.round(pixels[:, :, :3] * 255).astype(int)
    target = np.array(hex_rgb(color) if isinstance(color, str) else color)
    mask = np.all(np.abs(rgb - target) <= tolerance, axis=2)
    return int(mask.sum()), int(mask.any(axis=0).sum())
