"""`dojo_client.tune` with real Ray Tune on a two-node Ray cluster, one `dojo serve` per node.

The two nodes are `ray.cluster_utils.Cluster` raylets on this machine, each started with its
own ``DOJO_ADDRESS`` (its node's server), as a real cluster sets it in each worker's
environment: the trials reach both servers only through the node Ray places them on. Each node
has one CPU, so two trials run at once, one per node. Skipped only when Ray is not installed;
scripts/test.sh installs it and sets DOJO_REQUIRE_RAY=1, which turns the skip into a failure.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator

import pytest

try:
    import ray
    from ray import tune
    from ray.cluster_utils import Cluster
    from ray.tune.schedulers import ASHAScheduler, PopulationBasedTraining
    from ray.tune.search.optuna import OptunaSearch
    from ray.tune.trainable import trainable as trainable_module
except ImportError as e:
    if os.environ.get("DOJO_REQUIRE_RAY"):
        raise
    pytest.skip(
        f"Ray Tune is not installed ({e}): pip install './clients/python[test,ray]'",
        allow_module_level=True,
    )

from dojo_client import Client, InitFrom, Job, JobState
from dojo_client.tune import CHECKPOINT_FILE, TRIAL_LABEL, best_trial, dojo_trainable

from dojo_server import DojoServer
from helpers import MEMORY_LIMIT_MB

#: Pendulum SAC small enough that a trial of a few thousand steps takes about a second.
TUNE_SAC = {"net_arch": [16, 16], "batch_size": 32, "learning_starts": 100, "buffer_size": 10_000}
LEARNING_RATE = tune.loguniform(1e-4, 3e-3)


@pytest.fixture(scope="module")
def servers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[DojoServer]]:
    """Two `dojo serve`, one per Ray node, each with its own data directory."""
    started: list[DojoServer] = []
    try:
        for node in ("node-a", "node-b"):
            data = tmp_path_factory.mktemp(node) / "data"
            srv = DojoServer(data, "--max-jobs", "2", "--memory-limit-mb", str(MEMORY_LIMIT_MB))
            started.append(srv.start())
        yield started
    finally:
        for srv in started:
            srv.stop()


@pytest.fixture(scope="module")
def cluster(servers: list[DojoServer]) -> Iterator[Cluster]:
    """A Ray cluster of two one-CPU nodes; node i's processes have DOJO_ADDRESS=server i."""
    a, b = (srv.address for srv in servers)
    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "env_vars": {"DOJO_ADDRESS": a}, "include_dashboard": False},
        enable_token_auth=False,  # nothing written to ~/.ray
    )
    try:
        cluster.add_node(num_cpus=1, env_vars={"DOJO_ADDRESS": b})
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, logging_level="warning", log_to_driver=False)
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()


def _jobs(servers: list[DojoServer], **labels: str) -> dict[str, list[Job]]:
    """Each server's jobs carrying `labels`, by address, oldest first."""
    out = {}
    for srv in servers:
        with Client(srv.address) as c:
            out[srv.address] = list(reversed(c.list_jobs(labels=labels)))
    return out


def _trial(job: Job) -> str:
    """The Tune trial a job ran for."""
    return job.spec.labels[TRIAL_LABEL]


def test_optuna_and_asha_run_every_trial_as_a_job_on_its_node(
    servers: list[DojoServer], cluster: Cluster, tmp_path: Path
) -> None:
    # ASHA ends every trial, at its max_t of 6 evaluations or before: the jobs' budget is far
    # beyond, so none runs out on its own while Tune decides (a job trains on meanwhile).
    every, max_t = 500, 6
    trainable = dojo_trainable(
        "sac", "Pendulum-v1", 200_000, eval_every_steps=every, eval_episodes=2,
        hyperparams=TUNE_SAC, labels={"test": "asha"}, keep_checkpoints=2,
    )  # fmt: skip
    tuner = tune.Tuner(
        trainable,
        param_space={"learning_rate": LEARNING_RATE, "tau": tune.uniform(0.005, 0.05)},
        tune_config=tune.TuneConfig(
            metric="eval_mean_return",
            mode="max",
            num_samples=6,
            search_alg=OptunaSearch(seed=0),  # TPE
            scheduler=ASHAScheduler(max_t=max_t, grace_period=1, reduction_factor=2),
        ),
        run_config=tune.RunConfig(storage_path=str(tmp_path), name="asha", verbose=0),
    )
    results = tuner.fit()
    assert not results.errors, results.errors
    finals = {r.metrics["trial_id"]: r for r in results}
    assert len(finals) == 6

    # Every trial ran as exactly one job, on the server of the node it ran on; both nodes ran some.
    jobs = _jobs(servers, test="asha")
    by_trial = {
        j.spec.labels[TRIAL_LABEL]: (address, j) for address, js in jobs.items() for j in js
    }
    assert sum(map(len, jobs.values())) == 6
    assert sorted(by_trial) == sorted(finals)
    assert all(jobs.values()), {a: len(js) for a, js in jobs.items()}
    for trial_id, r in finals.items():
        address, job = by_trial[trial_id]
        assert (r.metrics["address"], r.metrics["job_id"]) == (address, job.job_id)
        assert job.spec.hyperparams == {**TUNE_SAC, **r.config}
        assert job.spec.checkpoint_every_steps == every and job.spec.keep_checkpoints == 2
        assert r.metrics["steps"] == every * r.metrics["training_iteration"]
        # Tune ended the trial (pruned or at max_t): its job was stopped, a little later.
        assert job.state == JobState.STOPPED and job.reason == "stopped by request", job
        assert r.metrics["steps"] <= job.steps_done < job.spec.total_steps
        assert r.metrics["job_state"] == "RUNNING"  # as reported: Tune ended it, not dojo

    # ASHA pruned some trials before max_t, and let others reach it.
    iterations = sorted(r.metrics["training_iteration"] for r in finals.values())
    assert iterations[0] < max_t == iterations[-1], iterations

    best = best_trial(results)
    top = max(finals.values(), key=lambda r: r.metrics["eval_mean_return"])
    assert best.trial_id == top.metrics["trial_id"]
    assert best.config == top.config == results.get_best_result().config
    assert best.score == top.metrics["eval_mean_return"]
    assert (best.address, best.job_id) == (top.metrics["address"], top.metrics["job_id"])
    assert str(best).startswith(f"best trial {best.trial_id}: eval_mean_return {best.score:.2f}")


# With jobs this fast a reused actor would run both trials in turn on one node.
@pytest.mark.filterwarnings("ignore:Consider boosting PBT performance")
def test_pbt_exploits_through_init_from_on_the_donors_server(
    servers: list[DojoServer], cluster: Cluster, tmp_path: Path
) -> None:
    steps, every = 4000, 500
    trainable = dojo_trainable(
        "sac",
        "Pendulum-v1",
        steps,
        eval_every_steps=every,
        eval_episodes=2,
        hyperparams=TUNE_SAC,
        labels={"test": "pbt"},
        keep_checkpoints=steps // every,  # all: these jobs evaluate faster than Tune reads
    )
    # Synchronous PBT: at every second evaluation the trials wait for each other, then the
    # worse clones the better (quantile 0.5 of two), whatever the timing. The waiting trials
    # are paused (their jobs stopped) and resumed from their own checkpoints, also forks.
    pbt = PopulationBasedTraining(
        time_attr="training_iteration",
        perturbation_interval=2,
        hyperparam_mutations={"learning_rate": LEARNING_RATE},
        quantile_fraction=0.5,
        synch=True,
    )
    tuner = tune.Tuner(
        trainable,
        param_space={"learning_rate": LEARNING_RATE},
        tune_config=tune.TuneConfig(
            metric="eval_mean_return",
            mode="max",
            num_samples=2,
            scheduler=pbt,
        ),
        run_config=tune.RunConfig(storage_path=str(tmp_path), name="pbt", verbose=0),
    )
    results = tuner.fit()
    assert not results.errors, results.errors
    trials = {r.metrics["trial_id"] for r in results}
    assert len(trials) == 2

    jobs = _jobs(servers, test="pbt")
    every_job = {(address, j.job_id): j for address, js in jobs.items() for j in js}
    assert {j.spec.labels[TRIAL_LABEL] for j in every_job.values()} == trials
    forks = [(a, j) for (a, _), j in every_job.items() if j.spec.init_from is not None]
    exploits = []
    for address, fork in forks:
        # A fork runs on the server that holds its source, from the checkpoint saved with a
        # reported evaluation, with the source's replay buffer (SAC) and the trial's budget.
        assert fork.spec.init_from is not None
        assert (address, fork.spec.init_from.job_id) in every_job, (address, fork)
        source = every_job[(address, fork.spec.init_from.job_id)]
        assert fork.init_from_step > 0 and fork.init_from_step % every == 0
        assert fork.spec.init_from == InitFrom(source.job_id, fork.init_from_step, True)
        assert fork.spec.total_steps == steps
        if _trial(fork) != _trial(source):
            # PBT's exploit, with the learning rate its explore step perturbed.
            assert (
                fork.spec.hyperparams["learning_rate"] != source.spec.hyperparams["learning_rate"]
            )
            exploits.append((address, fork))
    assert exploits, [(a, j.job_id, j.spec.labels, j.spec.init_from) for a, j in forks]
    # The two trials started at once, one per node, so each has a fresh job on its own node's
    # server; the first exploit then forks the donor's job on the donor's server, the other.
    fresh = {_trial(j): a for (a, _), j in every_job.items() if j.spec.init_from is None}
    assert len(fresh) == 2 and len(set(fresh.values())) == 2, fresh
    assert any(a != fresh[_trial(fork)] for a, fork in exploits), exploits

    # Each trial's last job spent the budget (done=True); every job has ended.
    for r in results:
        assert r.metrics["done"] and r.metrics["steps"] == steps, r.metrics
        last = every_job[(r.metrics["address"], r.metrics["job_id"])]
        assert last.state == JobState.SUCCEEDED and last.steps_done == steps, last
        assert last.last_evaluation is not None
        assert last.last_evaluation.mean_return == r.metrics["eval_mean_return"]
    assert all(j.ended for j in every_job.values())
    best = best_trial(results)
    assert best.trial_id in trials and "learning_rate=" in str(best)


def test_the_factory_refuses_specs_no_trial_could_report_on() -> None:
    with pytest.raises(ValueError, match="eval_every_steps must be > 0"):
        dojo_trainable("sac", "Pendulum-v1", 1000, eval_every_steps=0)
    with pytest.raises(ValueError, match="total_steps 400 is less than eval_every_steps 500"):
        dojo_trainable("sac", "Pendulum-v1", 400, eval_every_steps=500)
    with pytest.raises(ValueError, match="keep_checkpoints must be >= 1"):
        dojo_trainable("sac", "Pendulum-v1", 1000, eval_every_steps=500, keep_checkpoints=0)
    cls = dojo_trainable("td3", "Pendulum-v1", 1000, eval_every_steps=500, name="td3_pendulum")
    assert cls.__name__ == "td3_pendulum" and cls.base_spec.checkpoint_every_steps == 500


def test_restores_outside_tune_fork_supersede_and_end_at_the_budget(
    servers: list[DojoServer], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The trainable driven by hand, as Tune's actor would: a trial restored by a new actor
    while its old job still runs (a lost actor), and a restore of the budget's last result."""
    monkeypatch.setattr(trainable_module, "DEFAULT_STORAGE_PATH", str(tmp_path / "logs"))
    srv = servers[0]
    cls = dojo_trainable(
        "sac", "Pendulum-v1", 1500, eval_every_steps=500, eval_episodes=2,
        hyperparams=TUNE_SAC, labels={"test": "direct"}, address=srv.address,
    )  # fmt: skip
    # reset_config (Tune's reuse of an actor for another config) stops the running job.
    first = cls(config={"learning_rate": 2e-3})
    r0 = first.train()
    assert first.reset({"learning_rate": 1e-3, "seed": 4})
    with Client(srv.address) as c:
        assert c.get_job(r0["job_id"]).state == JobState.STOPPED
    r1 = first.train()  # a fresh job of the new config
    assert r1["job_id"] != r0["job_id"]
    assert (r1["steps"], r1["training_iteration"], r1["job_state"]) == (500, 1, "RUNNING")
    assert r1["address"] == srv.address and r1["episodes"] == 2  # two 250-step episodes
    saved = tmp_path / "at-500"
    saved.mkdir()
    first.save_checkpoint(str(saved))
    record = json.loads((saved / CHECKPOINT_FILE).read_text())
    assert (record["address"], record["job_id"], record["step"]) == (srv.address, r1["job_id"], 500)

    second = cls(config={"learning_rate": 5e-4})  # the same trial ("default") on a new actor
    second.load_checkpoint(str(saved))
    with Client(srv.address) as c:
        old = c.get_job(r1["job_id"])
        assert old.state == JobState.STOPPED, old  # superseded by the fork
        r2 = second.train()
        assert r2["steps"] == 1000 and r2["job_id"] != r1["job_id"]
        fork = c.get_job(r2["job_id"])
        assert fork.spec.init_from == InitFrom(r1["job_id"], 500, replay_buffer=True)
        assert fork.init_from_step == 500
        assert fork.spec.seed == 0 and fork.spec.hyperparams["learning_rate"] == 5e-4
        r3 = second.train()
        assert r3["done"] and r3["steps"] == 1500 and r3["job_state"] == "SUCCEEDED"
        at_budget = tmp_path / "at-1500"
        at_budget.mkdir()
        second.save_checkpoint(str(at_budget))

        jobs = len(c.list_jobs(labels={"test": "direct"}))
        third = cls(config={"learning_rate": 5e-4})
        third.load_checkpoint(str(at_budget))
        r4 = third.step()  # nothing left to train: the saved final result, done, no new job
        assert r4["done"] and (r4["job_id"], r4["steps"]) == (r2["job_id"], 1500)
        assert r4["eval_mean_return"] == r3["eval_mean_return"]
        assert len(c.list_jobs(labels={"test": "direct"})) == jobs == 3
    for t in (first, second, third):
        t.stop()
