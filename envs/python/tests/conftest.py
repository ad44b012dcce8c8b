"""Shared fixtures: Rust references (trajectories, server GIFs) written by Rust examples now."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def trajectories(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Every environment's trajectory from ``envs/examples/python_trajectories.rs``.

    Generated now, by the same checkout's Rust code, so the comparison is against this build
    and a fresh clone needs nothing but cargo.
    """
    out = tmp_path_factory.mktemp("rust") / "trajectories.json"
    cmd = [
        os.environ.get("CARGO", "cargo"),
        "run",
        "--release",
        "--quiet",
        "-p",
        "dojo-envs",
        "--example",
        "python_trajectories",
        "--",
        str(out),
    ]
    subprocess.run(cmd, cwd=ROOT, check=True)
    return json.loads(out.read_text())


@pytest.fixture(scope="session")
def server_gifs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The folder and index of ``examples/python_gifs.rs``'s GIFs, one seeded episode each.

    Each is what the server's RenderEpisode sends for those frames (``dojo::render::gif``),
    made now by this checkout's Rust code.
    """
    out = tmp_path_factory.mktemp("gifs")
    cmd = [
        os.environ.get("CARGO", "cargo"),
        "run",
        "--release",
        "--quiet",
        "--example",
        "python_gifs",
        "--",
        str(out),
    ]
    subprocess.run(cmd, cwd=ROOT, check=True)
    return out, json.loads((out / "index.json").read_text())
