"""`dojo-client tensorboard`: the event files, read back with TensorBoard's own
EventAccumulator, hold every episode's return at its step, the losses and evaluations, and the
hyperparameters; a second run appends nothing twice; `--follow` picks up a job started after
it began and writes it as it runs."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dojo_client import Client, Job
from dojo_client import tensorboard as tb
from dojo_client.cli import main as cli_main

from helpers import TINY_SAC


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_a_finished_job_is_written_with_every_episode_at_its_step(
    client: Client, finished_job: Job, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--address", client.address, "tensorboard", "--logdir", str(tmp_path)]
    assert cli_main(argv + [finished_job.job_id]) == 0
    run_dir = tmp_path / tb.run_name(finished_job)
    assert capsys.readouterr().out.split() == [str(run_dir)]
    assert run_dir.name == f"{finished_job.job_id}-finished"
    episodes = client.episodes(finished_job.job_id)
    got = scalars(run_dir)
    returns = got["charts/episodic_return"]
    assert [s for s, _ in returns] == [e.total_steps for e in episodes]
    assert [v for _, v in returns] == pytest.approx([e.episode_return for e in episodes], rel=1e-6)
    assert [s for s, _ in got["charts/mean_100_return"]] == [e.total_steps for e in episodes]
    assert "losses/qf_loss" in got and "losses/alpha" in got and "charts/SPS" in got
    evaluations = [(s, v) for s, v in got["eval/mean_return"]]
    assert [s for s, _ in evaluations] == [1000, 2000]
    assert evaluations[-1][1] == pytest.approx(finished_job.last_evaluation.mean_return, rel=1e-6)
    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    assert "hyperparameters/text_summary" in acc.Tags()["tensors"]

    # Again: nothing is written twice.
    assert cli_main(argv + [finished_job.job_id]) == 0
    assert scalars(run_dir)["charts/episodic_return"] == returns


def test_follow_picks_up_new_jobs_and_writes_them_as_they_run(
    client: Client, tmp_path: Path
) -> None:
    done = threading.Event()
    written: list[Path] = []

    def follow() -> None:
        written.extend(tb.export(client, tmp_path, follow=True, stop=done.is_set))

    follower = threading.Thread(target=follow, daemon=True)
    follower.start()
    job = client.start_job(
        "sac", "Pendulum-v1", 3000, seed=2, hyperparams=TINY_SAC, name="followed"
    )
    run_dir = tmp_path / tb.run_name(job)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if run_dir.exists() and "charts/episodic_return" in scalars(run_dir):
            break
        time.sleep(0.2)
    ended = client.wait(job.job_id, timeout=60)
    time.sleep(1.0)  # the follower's thread reads the stream's end
    done.set()
    follower.join(timeout=30)
    assert not follower.is_alive()
    assert run_dir in written
    steps = [s for s, _ in scalars(run_dir)["charts/episodic_return"]]
    assert steps == [200 * (i + 1) for i in range(ended.episodes_done)]
