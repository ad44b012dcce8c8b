"""Sweeps against two live `dojo serve` processes standing for two machines: the table, the
labels each server lists, the plot's bands, one job per server at a time, and Ctrl-C."""

from __future__ import annotations

import itertools
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from dojo_client import Client, JobState, Sweep
from dojo_client.cli import main
from dojo_client.plot import BAND_ALPHA, SWEEP_COLORS

from dojo_server import DojoServer
from helpers import TINY_SAC, blend, colour_columns

#: The two configurations: a large and a small learning rate, on top of TINY_SAC.
LEARNING_RATES = "3e-3,1e-4"


def _table(out: str) -> dict[str, list[str]]:
    """The sweep table's rows by CONFIG, each split into cells."""
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("CONFIG"))
    rows = {}
    for line in lines[start + 1 :]:
        if line.startswith("#"):
            break
        cells = line.split()
        rows[cells[0]] = cells
    return rows


def test_sweep_over_two_servers_prints_the_table_and_plots_a_band_per_configuration(
    server: DojoServer, second_server: DojoServer, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    png = tmp_path / "sweep.png"
    argv = ["sweep", "sac", "Pendulum-v1", "--steps", "3000", "--eval-every", "1000",
            "--eval-episodes", "2", "--seeds", "0-2", "--name", "two-servers",
            "--set", f"learning_rate={LEARNING_RATES}", "--plot", str(png),
            "--address", server.address, "--address", second_server.address]  # fmt: skip
    for key, value in TINY_SAC.items():
        argv += ["--set", f"{key}={value}".replace(" ", "")]
    started = time.monotonic()
    assert main(argv) == 0
    elapsed = time.monotonic() - started
    out = capsys.readouterr().out

    rows = _table(out)
    assert set(rows) == {"0", "1"}, out
    for config, learning_rate in (("0", "0.003"), ("1", "0.0001")):
        cells = rows[config]
        assert cells[1] == learning_rate and cells[2] == "3", cells  # n = 3 seeds
        assert cells[5] == "3000" and len(cells) == 6, cells  # final step, and no NOTE

    # Every job carries the sweep's labels, and each server ran some of them.
    jobs = {}
    for srv in (server, second_server):
        with Client(srv.address) as c:
            listed = c.list_jobs(labels={"sweep": "two-servers"})
        assert listed, f"no job of the sweep ran on {srv.address}"
        jobs.update({(j.spec.labels["config"], j.spec.labels["seed"]): j for j in listed})
    assert set(jobs) == {(c, s) for c in "01" for s in "012"}
    assert {j.state for j in jobs.values()} == {JobState.SUCCEEDED}
    # The table's mean is the mean of the jobs' last evaluations.
    for config in "01":
        finals = [jobs[(config, s)].last_evaluation for s in "012"]
        assert all(f is not None and f.total_steps == 3000 for f in finals)
        mean = sum(f.mean_return for f in finals if f) / 3
        assert f"{mean:.2f}" == rows[config][3]

    # One mean line per configuration across the axes, in its colour, and its band: the
    # colour over white, or where the bands overlap, the second over the first.
    first, second = (blend(c, BAND_ALPHA) for c in SWEEP_COLORS[:2])
    overlap = colour_columns(png, blend(SWEEP_COLORS[1], BAND_ALPHA, over=first), tolerance=1)
    for i, band in enumerate((first, second)):
        assert colour_columns(png, SWEEP_COLORS[i])[1] > 300, i
        pixels = colour_columns(png, band, tolerance=1)[0] + overlap[0]
        assert pixels > 500, (i, pixels, overlap)
    assert colour_columns(png, SWEEP_COLORS[2])[0] == 0  # no third configuration
    assert elapsed < 30, elapsed


def test_one_job_per_server_at_a_time_from_python(
    server: DojoServer, second_server: DojoServer
) -> None:
    sweep = Sweep(
        "sac", "Pendulum-v1", 1000, seeds=[0, 1, 2, 3], hyperparams=TINY_SAC,
        eval_every=500, eval_episodes=1, name="one-at-a-time",
    )  # fmt: skip
    lines: list[str] = []
    with Client(server.address) as a, Client(second_server.address) as b:
        result = sweep.run([a, b], jobs_per_server=1, poll_interval=0.1, progress=lines.append)
        per_server = [c.list_jobs(labels={"sweep": "one-at-a-time"}) for c in (a, b)]
    (config,) = result.configs
    assert config.n == 4 and config.steps == (1000, 1000) and config.note() == ""
    assert sum(line.startswith("submitted job-") for line in lines) == 4
    # Each server ran some; the next run goes to whichever has room first, so not always 2+2.
    assert sorted(len(jobs) for jobs in per_server) in ([1, 3], [2, 2]), per_server
    for jobs in per_server:  # one at a time: each job submitted after the previous ended
        ordered = sorted(jobs, key=lambda j: int(j.job_id.split("-")[1]))
        for older, newer in itertools.pairwise(ordered):
            assert older.ended_at and newer.created_at and newer.created_at >= older.ended_at

    with Client(server.address) as a:  # a name in use is refused before anything runs
        with pytest.raises(ValueError, match="the sweep name 'one-at-a-time' is taken"):
            sweep.run([a])


def test_ctrl_c_stops_the_jobs_and_prints_the_partial_table(
    server: DojoServer, second_server: DojoServer, tmp_path: Path
) -> None:
    script = Path(sys.executable).parent / "dojo-client"
    argv = [str(script), "sweep", "sac", "Pendulum-v1", "--steps", "10000000",
            "--eval-every", "500", "--eval-episodes", "1", "--name", "interrupted",
            "--set", "net_arch=[16,16]", "--set", "batch_size=16", "--set", "learning_starts=100",
            "--set", "learning_rate=1e-3,3e-4",
            "--address", server.address, "--address", second_server.address]  # fmt: skip
    # stderr to a file, so it can never fill a pipe; PYTHONFAULTHANDLER makes SIGABRT print
    # every thread's stack there, to show where a sweep that does not stop is stuck.
    stderr = (tmp_path / "stderr.txt").open("w+")
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=stderr, text=True, env=env)
    assert proc.stdout is not None
    lines: queue.Queue[str] = queue.Queue()  # stdout, line by line, read by a thread
    reader = threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True)
    reader.start()
    seen: list[str] = []
    try:
        deadline = time.monotonic() + 20
        while sum(x.startswith("# submitted job-") for x in seen) < 2:
            assert time.monotonic() < deadline, f"the sweep did not submit its two jobs: {seen}"
            try:
                seen.append(lines.get(timeout=0.1))
            except queue.Empty:
                pass
        time.sleep(1.0)  # let them train a little
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            proc.wait(timeout=10)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    while not lines.empty():
        seen.append(lines.get())
    stderr.seek(0)
    out, err = "".join(seen), stderr.read()
    stderr.close()
    assert proc.returncode == 130, f"exit {proc.returncode}\nstdout:\n{out}\nstderr:\n{err}"
    assert "# interrupted: the unfinished jobs were stopped; partial results" in out, out
    rows = _table(out)
    assert set(rows) == {"0", "1"}, out
    assert all(row[-2:] == ["1", "STOPPED"] for row in rows.values()), out
    for srv in (server, second_server):
        with Client(srv.address) as c:
            jobs = c.list_jobs(labels={"sweep": "interrupted"})
        assert [j.state for j in jobs] == [JobState.STOPPED], srv.address
