"""Every Client method against a live `dojo serve`."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import grpc
import numpy as np
import pytest

import dojo_client
from dojo_client import (
    CheckpointEvent,
    Client,
    EpisodeEvent,
    EvaluationEvent,
    FailedPrecondition,
    InvalidArgument,
    Job,
    JobState,
    StateChangeEvent,
    UpdateEvent,
)
from dojo_client.safetensors import read as read_safetensors

from helpers import SMALL_SAC, long_job


def test_environments_list_spaces_and_parameters(client: Client) -> None:
    envs = {e.id: e for e in client.environments()}
    assert {"Pendulum-v1", "CartPole-v1", "LunarLanderContinuous-v3", "FetchReach-v4"} <= set(envs)
    pendulum = envs["Pendulum-v1"]
    assert pendulum.observation_space.shape == [3]
    assert pendulum.action_space.shape == [1]
    assert pendulum.action_space.low == [-2.0] and pendulum.action_space.high == [2.0]
    assert pendulum.max_episode_steps == 200
    g = {p.name: p for p in pendulum.parameters}["g"]
    assert (g.kind, g.default, g.min, g.max) == ("float", 10.0, 0.0, 50.0)
    assert envs["FetchReach-v4"].goal_conditioned
    reward_type = {p.name: p for p in envs["FetchReach-v4"].parameters}["reward_type"]
    assert reward_type.kind == "choice" and "dense" in (reward_type.options or [])


def test_algorithms_list_defaults_and_presets(client: Client) -> None:
    algos = {a.name: a for a in client.algorithms()}
    assert {"sac", "td3", "ddpg"} <= set(algos)
    sac = algos["sac"]
    assert sac.defaults["ent_coef"] == "auto"
    assert isinstance(sac.defaults["batch_size"], int)
    assert isinstance(sac.defaults["net_arch"], list)
    assert "Pendulum-v1" in sac.presets


def test_start_job_echoes_spec_and_resolves_hyperparams(client: Client) -> None:
    job = client.start_job(
        "sac",
        "Pendulum-v1",
        2000,
        seed=3,
        hyperparams=SMALL_SAC,
        env_params={"g": 9.81},
        stop_score=-100.0,
        name="echo",
        labels={"test": "echo"},
    )
    assert isinstance(job, Job)
    assert job.job_id.startswith("job-")
    assert job.state in (JobState.PENDING, JobState.RUNNING, JobState.SUCCEEDED)
    spec = job.spec
    assert (spec.algo, spec.env, spec.total_steps, spec.seed) == ("sac", "Pendulum-v1", 2000, 3)
    assert spec.hyperparams == SMALL_SAC
    assert spec.env_params == {"g": 9.81}
    assert spec.stop_score == -100.0
    assert (spec.name, spec.labels) == ("echo", {"test": "echo"})
    # The resolved set has every hyperparameter, the overrides included.
    assert job.hyperparams["net_arch"] == [64, 64]
    assert job.hyperparams["batch_size"] == 64
    assert "gamma" in job.hyperparams and "tau" in job.hyperparams
    assert job.created_at is not None
    client.wait(job.job_id, timeout=60)


def test_get_job_of_a_finished_job(client: Client, finished_job: Job) -> None:
    job = client.get_job(finished_job.job_id)
    assert job.state is JobState.SUCCEEDED and job.ended
    assert job.reason == "budget of 2000 steps spent"
    assert job.steps_done == 2000
    assert job.episodes_done == 10  # Pendulum episodes are 200 steps
    assert job.mean_100 is not None and job.best_return is not None
    assert job.best_return >= job.mean_100
    assert job.last_evaluation is not None
    assert job.last_evaluation.total_steps == 2000 and job.last_evaluation.episodes == 2
    assert job.checkpoint_step == 2000
    assert job.created_at <= job.started_at <= job.ended_at


def test_list_jobs_filters_and_pages(client: Client) -> None:
    ids = [
        client.start_job("td3", "Pendulum-v1", 400, seed=i, labels={"batch": "list"}).job_id
        for i in range(3)
    ]
    for job_id in ids:
        client.wait(job_id, timeout=60)
    listed = client.list_jobs(labels={"batch": "list"})
    assert [j.job_id for j in listed] == ids[::-1]  # newest first
    paged = client.list_jobs(labels={"batch": "list"}, page_size=1)
    assert [j.job_id for j in paged] == ids[::-1]  # three pages followed
    assert [j.job_id for j in client.list_jobs(labels={"batch": "list"}, limit=2)] == ids[:0:-1]
    assert client.list_jobs(labels={"batch": "list"}, state="RUNNING") == []
    assert len(client.list_jobs(labels={"batch": "list"}, state=JobState.SUCCEEDED)) == 3
    assert client.list_jobs(labels={"batch": "nothing"}) == []
    with pytest.raises(ValueError, match="state must be one of"):
        client.list_jobs(state="DONE")


def test_watch_gives_the_whole_history_in_order(client: Client, finished_job: Job) -> None:
    events = list(client.watch(finished_job.job_id))
    assert [e.sequence for e in events] == list(range(1, len(events) + 1))
    first, last = events[0], events[-1]
    assert isinstance(first, StateChangeEvent) and first.state is JobState.PENDING
    assert isinstance(last, StateChangeEvent) and last.state is JobState.SUCCEEDED
    episodes = [e for e in events if isinstance(e, EpisodeEvent)]
    assert [e.episode for e in episodes] == list(range(1, 11))
    assert [e.total_steps for e in episodes] == [200 * i for i in range(1, 11)]
    assert all(e.length == 200 and e.time is not None for e in episodes)
    assert "losses/qf_loss" in episodes[-1].losses
    evals = [e for e in events if isinstance(e, EvaluationEvent)]
    assert [e.total_steps for e in evals] == [1000, 2000]
    assert any(isinstance(e, CheckpointEvent) and e.total_steps == 2000 for e in events)


def test_watch_from_an_episode(client: Client, finished_job: Job) -> None:
    events = list(client.watch(finished_job.job_id, from_episode=8))
    episodes = [e.episode for e in events if isinstance(e, EpisodeEvent)]
    assert episodes == [8, 9, 10]
    assert isinstance(events[-1], StateChangeEvent) and events[-1].state is JobState.SUCCEEDED


def test_watch_live_job_until_it_ends(client: Client) -> None:
    job = client.start_job("sac", "Pendulum-v1", 2000, hyperparams=SMALL_SAC)
    events = list(client.watch(job.job_id, timeout=60))
    assert events[-1].state is JobState.SUCCEEDED  # type: ignore[union-attr]
    assert sum(isinstance(e, EpisodeEvent) for e in events) == 10


def test_stop_job_and_wait_timeout(client: Client) -> None:
    job = long_job(client)
    with pytest.raises(TimeoutError):
        client.wait(job.job_id, timeout=0.5)
    stopped = client.stop_job(job.job_id)
    assert stopped.state is JobState.STOPPED
    assert stopped.reason == "stopped by request"
    assert client.wait(job.job_id, timeout=10).state is JobState.STOPPED
    with pytest.raises(dojo_client.FailedPrecondition) as err:
        client.stop_job(job.job_id)
    assert err.value.code is grpc.StatusCode.FAILED_PRECONDITION
    assert "already ended STOPPED" in err.value.message


def test_metrics_dataframe_columns(client: Client, finished_job: Job) -> None:
    df = client.metrics(finished_job.job_id)
    import pandas as pd

    assert isinstance(df, pd.DataFrame)
    fixed = list(dojo_client.EPISODE_COLUMNS)
    assert list(df.columns[: len(fixed)]) == fixed
    losses = list(df.columns[len(fixed) :])
    assert losses == sorted(losses) and all(c.startswith("losses/") for c in losses)
    assert {"losses/qf_loss", "losses/actor_loss", "losses/alpha"} <= set(losses)
    assert df["episode"].tolist() == list(range(1, 11))
    assert df["total_steps"].iloc[-1] == 2000
    assert df["mean_100"].iloc[-1] == pytest.approx(df["episode_return"].mean())
    assert df["best_return"].iloc[-1] == df["episode_return"].max()
    # Losses start after learning_starts (500 steps): the first episodes have none.
    assert math.isnan(df["losses/qf_loss"].iloc[0]) and not math.isnan(
        df["losses/qf_loss"].iloc[-1]
    )


def test_metrics_without_pandas_are_dicts(
    client: Client, finished_job: Job, monkeypatch: pytest.MonkeyPatch
) -> None:
    rows = client.metrics(finished_job.job_id, as_frame=False)
    assert isinstance(rows, list) and len(rows) == 10
    assert list(rows[0])[: len(dojo_client.EPISODE_COLUMNS)] == list(dojo_client.EPISODE_COLUMNS)
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now fails
    assert client.metrics(finished_job.job_id) == rows
    with pytest.raises(ImportError, match="needs pandas"):
        client.metrics(finished_job.job_id, as_frame=True)


def test_metrics_of_a_running_job_return_a_snapshot(client: Client) -> None:
    job = long_job(client)
    try:
        for event in client.watch(job.job_id, timeout=30):
            if isinstance(event, EpisodeEvent) and event.episode == 3:
                break
        df = client.metrics(job.job_id)  # returns although the job goes on
        assert len(df) >= 3
        assert df["episode"].tolist() == list(range(1, len(df) + 1))
    finally:
        client.stop_job(job.job_id)


def test_act_current_best_and_stochastic(client: Client, finished_job: Job) -> None:
    obs = [1.0, 0.0, 0.5]
    action = client.act(finished_job.job_id, obs)
    assert len(action) == 1 and -2.0 <= action[0] <= 2.0
    assert client.act(finished_job.job_id, np.array(obs)) == action  # numpy input, same answer
    best = client.act(finished_job.job_id, obs, policy="best")
    assert len(best) == 1
    samples = {client.act(finished_job.job_id, obs, stochastic=True, seed=s)[0] for s in range(5)}
    assert len(samples) > 1
    assert client.act(finished_job.job_id, obs, stochastic=True, seed=1) == client.act(
        finished_job.job_id, obs, stochastic=True, seed=1
    )
    with pytest.raises(dojo_client.InvalidArgument, match="observation"):
        client.act(finished_job.job_id, [1.0])
    with pytest.raises(ValueError, match="policy must be"):
        client.act(finished_job.job_id, obs, policy="worst")


def _numpy_actor(path: Path, description: dict, obs: list[float]) -> float:
    """The exported policy's deterministic action, computed from the files with numpy."""
    tensors, _ = read_safetensors(path)
    x = np.array(obs, dtype=np.float32)
    index = 0
    for layer in description["layers"]:
        w = tensors[f"{index}.weight"]
        b = tensors[f"{index}.bias"]
        assert w.shape == [layer["out"], layer["in"]]
        x = np.frombuffer(w.data, w.numpy_dtype).reshape(w.shape) @ x + np.frombuffer(
            b.data, b.numpy_dtype
        )
        index += 1
        if layer["activation"] == "ReLU":
            x = np.maximum(x, 0)
            index += 1  # the ReLU module takes an index in the Sequential
        elif layer["activation"] == "Tanh":
            x = np.tanh(x)
            index += 1
    n = len(description["action_space"]["low"])
    squashed = np.tanh(x[:n])  # squashed Gaussian: tanh(mean)
    low = np.array(description["action_space"]["low"])
    high = np.array(description["action_space"]["high"])
    return float((low + (squashed + 1) / 2 * (high - low))[0])


def test_export_policy_computes_what_act_answers(
    client: Client, finished_job: Job, tmp_path: Path
) -> None:
    out = client.export_policy(finished_job.job_id, tmp_path / "sub" / "pendulum.safetensors")
    assert out.safetensors_path == str(tmp_path / "sub" / "pendulum.safetensors")
    assert out.description_path == str(tmp_path / "sub" / "pendulum.json")
    assert json.loads(Path(out.description_path).read_text()) == out.description
    d = out.description
    assert (d["format"], d["algo"], d["env_id"], d["head"]) == (
        "dojo-policy-v1",
        "sac",
        "Pendulum-v1",
        "squashed_gaussian",
    )
    assert d["module"] == "Sequential(Linear(3, 64), ReLU(), Linear(64, 64), ReLU(), Linear(64, 2))"
    assert out.policy_step == 2000
    for obs in ([1.0, 0.0, 0.0], [0.0, 1.0, -3.0], [-0.7, 0.7, 2.5]):
        expected = client.act(finished_job.job_id, obs)[0]
        assert _numpy_actor(Path(out.safetensors_path), d, obs) == pytest.approx(expected, abs=1e-5)
    best = client.export_policy(finished_job.job_id, tmp_path / "best.safetensors", policy="best")
    assert Path(best.safetensors_path).stat().st_size > 0
    with pytest.raises(ValueError, match="weights file"):
        client.export_policy(finished_job.job_id, tmp_path / "policy.json")


def test_update_job_changes_a_paused_job_and_the_stream_records_it(client: Client) -> None:
    job = long_job(client)
    paused = client.pause_job(job.job_id)
    assert paused.state == JobState.PAUSED
    updated = client.update_job(
        job.job_id,
        total_steps=20_000_000,
        stop_score=-100.0,
        hyperparams={"learning_rate": 3e-4, "tau": 0.01},
        eval_every_steps=5000,
    )
    assert updated.state == JobState.PAUSED
    assert updated.spec.total_steps == 20_000_000 and updated.spec.stop_score == -100.0
    assert updated.spec.eval_every_steps == 5000
    assert updated.hyperparams["learning_rate"] == 3e-4 and updated.hyperparams["tau"] == 0.01
    cleared = client.update_job(job.job_id, clear_stop_score=True)
    assert cleared.spec.stop_score is None
    with pytest.raises(InvalidArgument) as e:
        client.update_job(job.job_id, hyperparams={"batch_size": 8})
    assert e.value.message.startswith("hyperparams.batch_size: sac: hyperparameter batch_size")
    assert e.value.message.endswith("learning_rate, tau, ent_coef, target_entropy")
    client.stop_job(job.job_id)
    events = [e for e in client.watch(job.job_id) if isinstance(e, UpdateEvent)]
    assert [u.total_steps for u in events] == [paused.checkpoint_step] * 2
    first, second = events
    assert [(c.name, c.old_value, c.new_value) for c in first.changes] == [
        ("learning_rate", 0.001, 0.0003),
        ("tau", 0.005, 0.01),
        ("total_steps", 10_000_000, 20_000_000),
        ("stop_score", None, -100),
        ("eval_every_steps", 0, 5000),
    ]
    assert second.summary == (
        f"hyperparameters changed at step {paused.checkpoint_step}: stop_score -100.0 -> null"
    )
    with pytest.raises(FailedPrecondition):
        client.update_job(job.job_id, total_steps=5)
