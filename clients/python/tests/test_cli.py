"""`dojo-client` against the live server: output and exit codes (0 ok, 1 FAILED, 2 usage or
connection error). Most run `main()` in-process; a few run the installed console script."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dojo_client import Client, Job, JobState
from dojo_client.cli import main, parse_assignment
from dojo_client.plot import MEAN_COLOR, RETURN_COLOR

from dojo_server import DojoServer, free_port
from helpers import PNG_SIGNATURE, colour_columns, long_job


def _script() -> str:
    """The installed console script, beside the running interpreter."""
    path = Path(sys.executable).parent / "dojo-client"
    found = str(path) if path.exists() else shutil.which("dojo-client")
    assert found, "the dojo-client console script is not installed"
    return found


def test_start_get_list_watch_plot_export(
    server: DojoServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = ["--address", server.address]
    start = "start sac Pendulum-v1 --steps 2000 --seed 5 --set net_arch=[64,64] --set batch_size=64"
    start += " --set learning_starts=500 --set ent_coef=auto --env-param g=9.81"
    code = main(a + start.split() + ["--name", "cli", "--label", "via=cli"])
    out = capsys.readouterr().out
    assert code == 0
    job_id = out.strip().splitlines()[-1]
    assert job_id.startswith("job-")

    png = tmp_path / "curve.png"
    assert main(a + ["watch", job_id, "--plot", str(png)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["EPISODE", "STEPS", "RETURN", "MEAN_100", "BEST", "LEN", "STEPS/S"]
    rows = [line.split() for line in table if line and line.lstrip()[0].isdigit()]
    assert [int(r[0]) for r in rows] == list(range(1, 11))
    assert [int(r[1]) for r in rows] == [200 * i for i in range(1, 11)]
    assert "# SUCCEEDED: budget of 2000 steps spent" in table
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    for color in (RETURN_COLOR, MEAN_COLOR):
        assert colour_columns(png, color)[1] > 300, color

    assert main(a + ["get", job_id]) == 0
    job = json.loads(capsys.readouterr().out)
    assert job["state"] == "SUCCEEDED" and job["job_id"] == job_id
    assert job["spec"]["hyperparams"] == {
        "net_arch": [64, 64], "batch_size": 64, "learning_starts": 500, "ent_coef": "auto"
    }  # fmt: skip
    assert job["spec"]["env_params"] == {"g": 9.81}
    assert job["spec"]["labels"] == {"via": "cli"}

    assert main(a + ["list", "--label", "via=cli", "--state", "succeeded"]) == 0
    listing = capsys.readouterr().out.splitlines()
    assert listing[0].split()[:2] == ["JOB", "STATE"]
    assert [line.split()[0] for line in listing[1:]] == [job_id]
    assert "2000/2000" in listing[1]

    weights = tmp_path / "p" / "policy.safetensors"
    assert main(a + ["export", job_id, str(weights), "--best"]) == 0
    assert capsys.readouterr().out.splitlines() == [str(weights), str(weights.with_suffix(".json"))]
    assert weights.stat().st_size > 0
    assert json.loads(weights.with_suffix(".json").read_text())["env_id"] == "Pendulum-v1"


def test_stop(server: DojoServer, client: Client, capsys: pytest.CaptureFixture[str]) -> None:
    job = long_job(client)
    assert main(["--address", server.address, "stop", job.job_id]) == 0
    assert capsys.readouterr().out.strip() == f"{job.job_id} STOPPED: stopped by request"
    # Stopping again is refused by the server: exit 2 with the status code.
    assert main(["--address", server.address, "stop", job.job_id]) == 2
    assert "FAILED_PRECONDITION" in capsys.readouterr().err


def test_pause_and_resume(
    server: DojoServer, client: Client, capsys: pytest.CaptureFixture[str]
) -> None:
    job = long_job(client)
    a = ["--address", server.address]
    assert main(a + ["pause", job.job_id]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{job.job_id} PAUSED: paused by request"), line
    paused = client.get_job(job.job_id)
    assert paused.state == JobState.PAUSED and not paused.state.ended
    assert [j.job_id for j in client.list_jobs("paused")] == [job.job_id]
    assert main(a + ["resume", job.job_id]) == 0
    assert capsys.readouterr().out.split()[1] in ("PENDING:", "RUNNING:")
    assert client.stop_job(job.job_id).state == JobState.STOPPED
    assert main(a + ["resume", job.job_id]) == 2
    assert "FAILED_PRECONDITION" in capsys.readouterr().err


def test_update(server: DojoServer, client: Client, capsys: pytest.CaptureFixture[str]) -> None:
    job = long_job(client)
    a = ["--address", server.address]
    client.pause_job(job.job_id)
    update = ["update", job.job_id, "--steps", "12000000", "--set", "learning_rate=lin_5e-4"]
    assert main(a + update + ["--set", "tau=0.02", "--eval-every", "4000"]) == 0
    line = capsys.readouterr().out.strip()
    expected = '"lin_0.0005"'
    assert line == f"{job.job_id} PAUSED: total_steps 12000000, learning_rate {expected}, tau 0.02"
    assert client.get_job(job.job_id).spec.eval_every_steps == 4000
    # A fixed hyperparameter: exit 2 with the server's message, naming those that can change.
    assert main(a + ["update", job.job_id, "--set", "gamma=0.9"]) == 2
    err = capsys.readouterr().err
    assert "INVALID_ARGUMENT" in err and "those that can: learning_rate, tau" in err
    assert main(a + ["update", job.job_id, "--stop-score", "1", "--clear-stop-score"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err
    client.stop_job(job.job_id)


def test_envs_and_algos(server: DojoServer, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--address", server.address, "envs"]) == 0
    assert "Pendulum-v1" in capsys.readouterr().out
    assert main(["--address", server.address, "algos"]) == 0
    assert "sac:" in capsys.readouterr().out


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2  # no command
    assert main(["start", "sac"]) == 2  # no env
    assert main(["start", "sac", "Pendulum-v1", "--set", "no-equals-sign"]) == 2
    assert main(["list", "--state", "DONE"]) == 2
    assert "usage: dojo-client" in capsys.readouterr().err
    assert main(["--help"]) == 0


def test_server_errors_and_no_server_exit_2(
    server: DojoServer, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--address", server.address, "get", "job-424242"]) == 2
    assert capsys.readouterr().err.strip() == 'dojo-client: NOT_FOUND: no job "job-424242"'
    assert main(["--address", server.address, "start", "sac", "Nope-v0"]) == 2
    assert "INVALID_ARGUMENT: spec.env_id" in capsys.readouterr().err
    assert main(["--address", f"127.0.0.1:{free_port()}", "list"]) == 2
    assert "UNAVAILABLE" in capsys.readouterr().err


def test_console_script_and_dojo_address(server: DojoServer, finished_job: Job) -> None:
    env = {**os.environ, "DOJO_ADDRESS": server.address}
    got = subprocess.run(
        [_script(), "get", finished_job.job_id], env=env, capture_output=True, text=True
    )
    assert got.returncode == 0, got.stderr
    assert json.loads(got.stdout)["state"] == "SUCCEEDED"
    env["DOJO_ADDRESS"] = f"127.0.0.1:{free_port()}"
    down = subprocess.run([_script(), "list"], env=env, capture_output=True, text=True)
    assert down.returncode == 2 and "UNAVAILABLE" in down.stderr
    usage = subprocess.run([_script(), "frobnicate"], env=env, capture_output=True, text=True)
    assert usage.returncode == 2 and "invalid choice" in usage.stderr


def test_parse_assignment_reads_json_else_string() -> None:
    assert parse_assignment("net_arch=[64, 64]") == ("net_arch", [64, 64])
    assert parse_assignment("learning_rate=3e-4") == ("learning_rate", 3e-4)
    assert parse_assignment("ent_coef=auto") == ("ent_coef", "auto")
    assert parse_assignment("use_sde=true") == ("use_sde", True)
    assert parse_assignment("schedule=lin_7.3e-4") == ("schedule", "lin_7.3e-4")


def test_watch_without_a_server_exits_2_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    started = time.monotonic()
    assert main(["--address", f"127.0.0.1:{free_port()}", "watch", "job-1"]) == 2
    assert "UNAVAILABLE" in capsys.readouterr().err
    assert time.monotonic() - started < 5  # no reconnect loop for a server never reached
