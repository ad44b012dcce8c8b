"""Shared fixtures: the Rust reference trajectories, written by a Rust example in this run."""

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
