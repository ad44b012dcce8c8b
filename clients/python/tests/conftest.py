"""Fixtures: a real `dojo serve` (release binary, free port, temporary data directory) and
clients and finished jobs on it. Every test talks to that live server over gRPC."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import pytest

from dojo_client import Client, Job

from dojo_server import DojoServer, dojo_binary
from helpers import MEMORY_LIMIT_MB, SMALL_SAC


def pytest_sessionstart(session: pytest.Session) -> None:
    """Fails the run at once, with the fix, when the server binary is missing."""
    binary = dojo_binary()
    if not binary.is_file():
        raise pytest.UsageError(
            f"dojo_client tests need the dojo release binary at {binary}; build it with "
            "`cargo build --release` (scripts/test.sh does) or point DOJO_BIN at it"
        )


def _session_server(tmp_path_factory: pytest.TempPathFactory, name: str) -> DojoServer:
    """A started `dojo serve` with two job slots and the tests' memory limit."""
    return DojoServer(
        tmp_path_factory.mktemp(name) / "data",
        "--max-jobs",
        "2",
        "--memory-limit-mb",
        str(MEMORY_LIMIT_MB),
    ).start()


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DojoServer]:
    """One `dojo serve` shared by the session's tests."""
    srv = _session_server(tmp_path_factory, "dojo")
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def second_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DojoServer]:
    """Another `dojo serve`, as a second machine, for tests that spread jobs over two."""
    srv = _session_server(tmp_path_factory, "dojo2")
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def client(server: DojoServer) -> Iterator[Client]:
    """A client of the session's server."""
    with Client(server.address, timeout=60) as c:
        yield c


@pytest.fixture(scope="session")
def finished_job(client: Client) -> Job:
    """A SAC Pendulum job of 2000 steps with evaluations, already SUCCEEDED."""
    job = client.start_job(
        "sac",
        "Pendulum-v1",
        2000,
        seed=7,
        hyperparams=SMALL_SAC,
        name="finished",
        labels={"fixture": "finished"},
        eval_every_steps=1000,
        eval_episodes=2,
    )
    done = client.wait(job.job_id, timeout=60)
    assert done.state == "SUCCEEDED", done
    return done


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    """A fresh data directory for a test's own server."""
    return tmp_path / "data"
