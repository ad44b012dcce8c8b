"""Early stopping, checkpoint retention and init_from through `Client` and `dojo-client`
(issue 13)."""

from __future__ import annotations

import pytest

from dojo_client import (
    Checkpoint,
    Client,
    EvaluationEvent,
    FailedPrecondition,
    InitFrom,
    InvalidArgument,
    JobState,
)
from dojo_client.cli import main

from dojo_server import DojoServer
from helpers import SMALL_SAC

#: No Pendulum evaluation can beat another by this much (returns lie in [-3300, 0]).
UNBEATABLE = 1e9


def test_patience_ends_the_job_at_evaluation_patience_plus_one(client: Client) -> None:
    job = client.start_job(
        "sac",
        "Pendulum-v1",
        100_000,
        seed=3,
        hyperparams=SMALL_SAC,
        eval_every_steps=500,
        eval_episodes=1,
        patience=2,
        min_delta=UNBEATABLE,
    )
    assert (job.spec.patience, job.spec.min_delta) == (2, UNBEATABLE)
    evaluations = [e for e in client.watch(job.job_id) if isinstance(e, EvaluationEvent)]
    done = client.get_job(job.job_id)
    assert done.state is JobState.SUCCEEDED
    assert [e.total_steps for e in evaluations] == [500, 1000, 1500]
    assert done.steps_done == 1500
    first = evaluations[0]
    assert done.reason == (
        f"no improvement in 2 evaluations (none beat {first.mean_return:.2f}, the evaluation "
        f"mean at step 500, by more than 1000000000)"
    )
    assert done.early_stop is not None
    assert (done.early_stop.evaluations, done.early_stop.without_improvement) == (3, 2)
    assert done.early_stop.reference_step == 500
    assert done.early_stop.reference_mean_return == first.mean_return


def test_patience_without_evaluations_is_invalid(client: Client) -> None:
    with pytest.raises(InvalidArgument) as refused:
        client.start_job("sac", "Pendulum-v1", 1000, hyperparams=SMALL_SAC, patience=3)
    assert refused.value.message.startswith("spec.patience: ")
    assert "spec.eval_every_steps" in refused.value.message
    with pytest.raises(InvalidArgument, match="spec.min_delta"):
        client.start_job(
            "sac", "Pendulum-v1", 1000, eval_every_steps=500, patience=3, min_delta=-1.0
        )


def test_list_checkpoints_keeps_the_latest_n_and_the_best(
    client: Client, server: DojoServer, capsys: pytest.CaptureFixture[str]
) -> None:
    job = client.start_job(
        "sac",
        "Pendulum-v1",
        3000,
        seed=4,
        hyperparams=SMALL_SAC,
        eval_every_steps=500,
        eval_episodes=1,
        checkpoint_every_steps=500,
        keep_checkpoints=2,
    )
    evaluations = [e for e in client.watch(job.job_id) if isinstance(e, EvaluationEvent)]
    kept = client.list_checkpoints(job.job_id)
    assert all(isinstance(c, Checkpoint) for c in kept)
    best = max(evaluations, key=lambda e: e.mean_return)  # max keeps the first of equals
    assert [c.total_steps for c in kept] == sorted({2500, 3000, best.total_steps})
    assert [c.total_steps for c in kept if c.latest] == [3000]
    assert [c.total_steps for c in kept if c.best] == [best.total_steps]
    means = {e.total_steps: e.mean_return for e in evaluations}
    assert all(c.eval_mean_return == means[c.total_steps] for c in kept)
    number = job.job_id.removeprefix("job-")
    files = sorted((server.data_dir / "jobs" / number / "checkpoints").glob("*.safetensors"))
    assert [f.stat().st_size for f in files] == [c.bytes for c in kept]
    assert all(c.time is not None for c in kept)

    assert main(["--address", server.address, "checkpoints", job.job_id]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["STEP", "WRITTEN", "BYTES", "EVAL_MEAN", "KEPT", "AS"]
    rows = {int(line.split()[0]): line for line in table[1:]}
    assert sorted(rows) == [c.total_steps for c in kept]
    assert rows[3000].endswith("latest") or rows[3000].endswith("latest, best")
    assert "best" in rows[best.total_steps]


def test_the_cli_starts_a_job_with_patience_and_retention(
    server: DojoServer, capsys: pytest.CaptureFixture[str]
) -> None:
    a = ["--address", server.address]
    start = "start sac Pendulum-v1 --steps 100000 --seed 2 --set net_arch=[64,64]"
    start += " --set batch_size=64 --set learning_starts=500 --eval-every 500 --eval-episodes 1"
    start += " --patience 1 --min-delta 1e9 --keep-checkpoints 3 --checkpoint-every 400"
    assert main(a + start.split()) == 0
    job_id = capsys.readouterr().out.strip().splitlines()[-1]
    assert main(a + ["watch", job_id, "--every", "1000"]) == 0
    out = capsys.readouterr().out
    assert "# SUCCEEDED: no improvement in 1 evaluation (none beat" in out
    with Client(server.address) as c:
        job = c.get_job(job_id)
        assert (job.spec.patience, job.spec.keep_checkpoints) == (1, 3)
        assert (job.spec.eval_episodes, job.spec.checkpoint_every_steps) == (1, 400)
        assert job.steps_done == 1000
        # Checkpoints at 400, 500 (the first evaluation, the best), 800 and 1000 (the end):
        # the latest 3 and the best.
        assert [k.total_steps for k in c.list_checkpoints(job_id)] == [500, 800, 1000]
    assert main(a + ["checkpoints", "job-99999"]) == 2
    assert "NOT_FOUND" in capsys.readouterr().err


def test_init_from_continues_a_finished_job_and_forks_one_from_the_cli(
    client: Client, server: DojoServer, capsys: pytest.CaptureFixture[str]
) -> None:
    source = client.start_job(
        "sac", "Pendulum-v1", 2000, seed=3, hyperparams=SMALL_SAC, labels={"init": "source"},
        eval_every_steps=1000, eval_episodes=1, checkpoint_every_steps=1000, keep_checkpoints=2,
    )  # fmt: skip
    source = client.wait(source.job_id, timeout=60)
    assert source.state == JobState.SUCCEEDED

    # Continue from the latest (a job id alone): the counts carry on, the budget counts from
    # the source's start, and the first evaluation is at the step it starts from.
    more = client.start_job(
        "sac", "Pendulum-v1", 3000, hyperparams=SMALL_SAC, init_from=source.job_id,
        eval_every_steps=1000, eval_episodes=1,
    )  # fmt: skip
    assert more.spec.init_from == InitFrom(source.job_id, "latest")
    assert more.init_from_step == 2000
    events = list(client.watch(more.job_id))
    evaluations = [e.total_steps for e in events if isinstance(e, EvaluationEvent)]
    assert evaluations == [2000, 3000]
    done = client.get_job(more.job_id)
    assert (done.state, done.steps_done) == (JobState.SUCCEEDED, 3000)
    assert done.episodes_done == 15  # the source's 10 episodes of 200 steps, then 5 more

    # A budget not beyond the checkpoint is refused, naming both.
    with pytest.raises(InvalidArgument, match="spec.total_steps: 2000 must exceed the step of "):
        client.start_job("sac", "Pendulum-v1", 2000, hyperparams=SMALL_SAC, init_from=source.job_id)
    # A step it does not keep is refused, naming those it keeps.
    with pytest.raises(FailedPrecondition, match="has no checkpoint at step 1500"):
        client.start_job(
            "sac", "Pendulum-v1", 4000, hyperparams=SMALL_SAC, init_from=f"{source.job_id}@1500"
        )

    # From the command line: a step, with the replay buffer and another learning rate.
    a = ["--address", server.address]
    start = "start sac Pendulum-v1 --steps 2500 --set learning_rate=1e-4 --init-replay-buffer"
    start += f" --init-from {source.job_id}@1000"
    assert main(a + start.split() + _small_sac_args()) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].endswith(f"sac on Pendulum-v1 from {source.job_id} at step 1000"), out
    fork = client.get_job(out[-1])
    assert fork.spec.init_from == InitFrom(source.job_id, 1000, replay_buffer=True)
    assert fork.init_from_step == 1000 and fork.spec.hyperparams["learning_rate"] == 1e-4


def _small_sac_args() -> list[str]:
    """SMALL_SAC as `--set` options."""
    return [arg for k, v in SMALL_SAC.items() for arg in ("--set", f"{k}={v}".replace(" ", ""))]
