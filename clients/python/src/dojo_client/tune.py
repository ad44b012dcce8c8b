"""Ray Tune over dojo: every trial is a dojo job on the dojo server beside its Ray worker.

    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    from dojo_client.tune import best_trial, dojo_trainable

    trainable = dojo_trainable(
        "sac", "Pendulum-v1", total_steps=20_000, eval_every_steps=2000,
        hyperparams={"net_arch": [64, 64]},          # fixed in every trial
    )
    tuner = tune.Tuner(
        trainable,
        param_space={"learning_rate": tune.loguniform(1e-4, 3e-3), "tau": tune.uniform(0.005, 0.1)},
        tune_config=tune.TuneConfig(
            metric="eval_mean_return", mode="max", num_samples=16,
            search_alg=OptunaSearch(), scheduler=ASHAScheduler(max_t=10, grace_period=2),
        ),
    )
    print(best_trial(tuner.fit()))   # best trial ...: eval_mean_return -160.31 at 20000 steps ...

A trial's config holds hyperparameters by Stable-Baselines3 name (merged over the fixed
`hyperparams`), and optionally ``seed``. Each `step()` of a trial returns after its job's next
deterministic evaluation, so one Tune iteration is `eval_every_steps` environment steps; the
job checkpoints at every evaluation, and `save_checkpoint` records which checkpoint goes with
the reported result. Tune's stop or prune stops the job (it ends STOPPED), and a restore (PBT's
exploit, a resumed trial) starts a new job from the recorded checkpoint with ``init_from``.

Which server: the one at `$DOJO_ADDRESS` of the Ray worker process the trial runs in (default
127.0.0.1:50051), read when the trial starts, so a cluster with one ``dojo serve`` per node
and ``DOJO_ADDRESS=127.0.0.1:50051`` in each worker's environment keeps every trial on its own
node (docs/SCALING.md). A restore starts its job on the server that holds the checkpoint,
which can be another node's: ``init_from`` only reads checkpoints of the same server, and
dojo has no checkpoint transfer between servers.

Needs the ``ray`` extra: ``pip install "dojo-client[ray]"`` (Ray Tune and Optuna).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Iterator, Mapping

try:
    from ray import tune
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError(
        f"dojo_client.tune needs Ray Tune ({e}); install it with: pip install 'dojo-client[ray]'"
    ) from e

from .client import Client, default_address
from .errors import DojoError, FailedPrecondition, NotFound
from .sweep import format_value
from .types import (
    CheckpointEvent,
    EpisodeEvent,
    EvaluationEvent,
    Event,
    InitFrom,
    Job,
    JobSpec,
    JobState,
    StateChangeEvent,
)

logger = logging.getLogger(__name__)

#: The label each trial's jobs carry, with the Tune trial id as value.
TRIAL_LABEL = "tune_trial"
#: The file `DojoTrainable.save_checkpoint` writes into Tune's checkpoint directory.
CHECKPOINT_FILE = "dojo_checkpoint.json"
#: The config key that sets the job's seed; every other key is a hyperparameter.
SEED_KEY = "seed"


class DojoTrialError(RuntimeError):
    """A trial's job failed on the server, or cannot be started from its checkpoint."""


class DojoTrainable(tune.Trainable):
    """A Ray Tune trial run as dojo jobs (the class API: `setup`, `step`, `save_checkpoint`,
    `load_checkpoint`, `reset_config`, `cleanup`).

    Use `dojo_trainable`, which returns a subclass with the class attributes set:
    `base_spec` (the job every trial starts from), `address` (None: ``$DOJO_ADDRESS`` of the
    worker), `token` (None: ``$DOJO_TOKEN`` of the worker, if set) and `replay_buffer`. A
    trial's jobs are labelled ``tune_trial=<trial id>`` and named after the trial. A job
    trains on while Tune handles its result, so a pruned trial's job stops a little past the
    step it reported.

    Results: ``eval_mean_return``, ``eval_std_return`` (and ``eval_success_rate`` on goal
    environments) of the evaluation the step waited for; ``steps`` (environment steps, also as
    Tune's ``timesteps_total``), ``episodes`` (training episodes, also ``episodes_total``),
    ``mean_100`` (NaN before the first episode); ``job_id``, ``address`` and ``job_state``.
    The last result of a job that ended has ``done=True``.
    """

    base_spec: ClassVar[JobSpec]
    address: ClassVar[str | None] = None
    token: ClassVar[str | None] = None
    replay_buffer: ClassVar[bool] = True

    # -- Tune's hooks --------------------------------------------------------------------

    def setup(self, config: dict[str, Any]) -> None:
        """Connects to the trial's dojo server; the job starts with the first `step`, or from
        a checkpoint in `load_checkpoint` (which Tune calls after this when restoring)."""
        if not hasattr(type(self), "base_spec"):
            raise TypeError("make the trainable with dojo_trainable(algo, env, ...)")
        self.home = self.address or default_address()
        self._token = self.token or os.environ.get("DOJO_TOKEN") or None
        self._clients: dict[str, Client] = {}
        self._forget_job()
        self._checkpoint: dict[str, Any] | None = None  # what save_checkpoint writes
        self._at_budget: dict[str, Any] | None = None  # restored at the end of the budget

    def step(self) -> dict[str, Any]:
        """Waits for the job's next evaluation and the checkpoint at its step; returns the
        result (with ``done=True`` once the job has ended). Starts the job on the first call."""
        if self._job is None:
            if self._at_budget is not None:
                return {**self._at_budget, "done": True}
            self._start(self._client_for(self.home))
        assert self._job is not None and self._events is not None
        evaluation: EvaluationEvent | None = None
        for event in self._events:
            if isinstance(event, EpisodeEvent):
                self._last_episode = event
            elif isinstance(event, EvaluationEvent) and event.total_steps > self._start_step:
                # (A job started from a checkpoint evaluates its start first: its source's
                # last result, already reported, so it is skipped.)
                evaluation = event
            elif (
                isinstance(event, CheckpointEvent)
                and evaluation is not None
                and event.total_steps >= evaluation.total_steps
            ):
                result = self._result(evaluation, event.total_steps, JobState.RUNNING)
                if evaluation.total_steps < self._job.spec.total_steps:
                    return result
                self._reported = result  # the budget's last one: report it with the end
                evaluation = None
            elif isinstance(event, StateChangeEvent) and event.state.ended:
                return self._ended(event, evaluation)
        raise DojoTrialError(f"the stream of {self._job.job_id} on {self._job_address} ended early")

    def save_checkpoint(self, checkpoint_dir: str) -> None:
        """Writes `CHECKPOINT_FILE`: the server, the job and the step of the dojo checkpoint
        at the last reported evaluation (and that result), which `load_checkpoint` forks."""
        if self._checkpoint is None:
            raise DojoTrialError(f"trial {self.trial_id} has no result to checkpoint yet")
        path = Path(checkpoint_dir) / CHECKPOINT_FILE
        path.write_text(json.dumps(self._checkpoint, indent=2) + "\n")

    def load_checkpoint(self, checkpoint_dir: str) -> None:
        """Stops this trial's job, if any, and starts one from the saved checkpoint with
        ``init_from``, on the server that holds it, with this trial's config.

        The trial's config may differ from the one the checkpoint was trained with (PBT's
        explore step perturbs it); the step and episode counts carry on, so the budget
        `base_spec.total_steps` still counts from the very first job's start.
        """
        saved = json.loads((Path(checkpoint_dir) / CHECKPOINT_FILE).read_text())
        self._stop_job()
        self._checkpoint = saved
        if saved["step"] >= self.base_spec.total_steps:
            self._at_budget = saved["result"]  # nothing left to train: the next step ends
            return
        client = self._client_for(saved["address"])
        source = client.get_job(saved["job_id"])
        own = source.spec.labels.get(TRIAL_LABEL) == self.trial_id
        if own and not source.ended:
            # This trial's job left running by a lost actor: Tune restores the trial from its
            # last checkpoint, so that job is superseded.
            _stop_quietly(client, source.job_id)
        # The buffer belongs to the learner's state; only off-policy algorithms have one.
        buffer = self.replay_buffer and "buffer_size" in source.hyperparams
        init = InitFrom(source.job_id, int(saved["step"]), replay_buffer=buffer)
        self._start(client, init)

    def reset_config(self, new_config: dict[str, Any]) -> bool:
        """Reuses this actor for a new config (``TuneConfig(reuse_actors=True)``): stops the
        current job; the next `step` starts a fresh job, or a following `load_checkpoint`
        forks one.

        Tune resets an actor to run another trial or to restart one from a checkpoint, never
        to change the running job's hyperparameters in place, so this does not UpdateJob.
        """
        self._stop_job()
        self._checkpoint = None
        self._at_budget = None
        self.config = new_config
        return True

    def cleanup(self) -> None:
        """Stops the job unless it has ended (Tune stopped or pruned the trial), and closes the
        connections."""
        self._stop_job()
        for client in self._clients.values():
            client.close()
        self._clients.clear()

    # -- the job -------------------------------------------------------------------------

    def job_spec(self, init_from: InitFrom | None = None) -> JobSpec:
        """The spec of this trial's next job: `base_spec` with the config's hyperparameters
        (and ``seed``), the trial's label and name, a checkpoint at every evaluation."""
        config = dict(self.config)
        seed = config.pop(SEED_KEY, self.base_spec.seed)
        base = self.base_spec
        return dataclasses.replace(
            base,
            seed=int(seed),
            hyperparams={**base.hyperparams, **config},
            labels={**base.labels, TRIAL_LABEL: self.trial_id},
            name=base.name or self.trial_name,
            checkpoint_every_steps=base.eval_every_steps,
            init_from=init_from,
        )

    def _start(self, client: Client, init_from: InitFrom | None = None) -> None:
        """Submits the trial's job and opens its stream."""
        try:
            job = client.submit(self.job_spec(init_from))
        except (NotFound, FailedPrecondition) as e:
            if init_from is None:
                raise
            raise DojoTrialError(
                f"trial {self.trial_id}: cannot start from {init_from} on {client.address} "
                f"({e.code_name}: {e.message}); a checkpoint must still be kept when a trial "
                "restores it: raise keep_checkpoints"
            ) from e
        if init_from is not None and job.spec.init_from is None:
            _stop_quietly(client, job.job_id)
            raise DojoTrialError(
                f"the dojo server at {client.address} ignored init_from (it predates it): "
                "upgrade it to restore trials from checkpoints"
            )
        self._job, self._job_address = job, client.address
        self._start_step = job.init_from_step
        self._events: Iterator[Event] | None = client.watch(job.job_id)
        logger.info("trial %s: %s on %s", self.trial_id, job.job_id, client.address)

    def _result(self, evaluation: EvaluationEvent, checkpoint_step: int, state: JobState) -> dict:
        """The result of an evaluation; records the checkpoint that goes with it."""
        assert self._job is not None
        episode = self._last_episode
        result: dict[str, Any] = {
            "eval_mean_return": evaluation.mean_return,
            "eval_std_return": evaluation.std_return,
            "steps": evaluation.total_steps,
            "timesteps_total": evaluation.total_steps,
            "episodes": episode.episode if episode else 0,
            "episodes_total": episode.episode if episode else 0,
            "mean_100": episode.mean_100 if episode else math.nan,
            "job_id": self._job.job_id,
            "address": self._job_address,
            "job_state": state.value,
        }
        if evaluation.success_rate is not None:
            result["eval_success_rate"] = evaluation.success_rate
        self._checkpoint = {
            "address": self._job_address,
            "job_id": self._job.job_id,
            "step": checkpoint_step,
            "result": result,
        }
        self._reported = result
        return result

    def _ended(self, event: StateChangeEvent, evaluation: EvaluationEvent | None) -> dict:
        """The final result of a job that ended (its last evaluation's), with ``done=True``."""
        assert self._job is not None
        job_id, address = self._job.job_id, self._job_address
        self._job_ended = True
        if event.state is JobState.FAILED:
            raise DojoTrialError(f"{job_id} on {address} FAILED: {event.reason}")
        if evaluation is not None:  # evaluated at its very end, without a checkpoint after
            self._result(evaluation, self._checkpoint_step_of(evaluation), event.state)
        if self._reported is None:
            raise DojoTrialError(
                f"{job_id} on {address} ended {event.state.value} ({event.reason}) before any "
                "evaluation: give it a budget of at least eval_every_steps"
            )
        return {**self._reported, "job_state": event.state.value, "done": True}

    def _checkpoint_step_of(self, evaluation: EvaluationEvent) -> int:
        """The step of the job's final checkpoint (written when it ended)."""
        assert self._job is not None
        job = self._clients[self._job_address].get_job(self._job.job_id)
        return max(job.checkpoint_step, evaluation.total_steps)

    def _stop_job(self) -> None:
        """Stops the current job unless it has ended, and forgets it."""
        if self._job is not None and not self._job_ended:
            _stop_quietly(self._clients[self._job_address], self._job.job_id)
        self._forget_job()

    def _forget_job(self) -> None:
        if getattr(self, "_events", None) is not None:
            self._events.close()  # type: ignore[union-attr]
        self._job: Job | None = None
        self._job_address = ""
        self._job_ended = False
        self._events = None
        self._start_step = 0
        self._last_episode: EpisodeEvent | None = None
        self._reported: dict[str, Any] | None = None

    def _client_for(self, address: str) -> Client:
        if address not in self._clients:
            self._clients[address] = Client(address, token=self._token)
        return self._clients[address]


def _stop_quietly(client: Client, job_id: str) -> None:
    """StopJob, for a job that may have ended meanwhile; other errors are logged, not raised
    (Tune is tearing the trial down)."""
    try:
        client.stop_job(job_id)
    except FailedPrecondition:
        pass  # ended on its own
    except DojoError as e:
        logger.warning("could not stop %s on %s: %s", job_id, client.address, e)


def dojo_trainable(
    algo: str,
    env: str,
    total_steps: int,
    *,
    eval_every_steps: int,
    eval_episodes: int = 0,
    hyperparams: Mapping[str, Any] | None = None,
    env_params: Mapping[str, Any] | None = None,
    seed: int = 0,
    stop_score: float | None = None,
    labels: Mapping[str, str] | None = None,
    keep_checkpoints: int = 5,
    replay_buffer: bool = True,
    address: str | None = None,
    token: str | None = None,
    name: str = "dojo",
) -> type[DojoTrainable]:
    """A `DojoTrainable` subclass whose trials train `algo` on `env` for `total_steps`
    environment steps each, to pass to ``tune.Tuner``.

    Each trial evaluates every `eval_every_steps` steps (`eval_episodes` episodes, 0: the
    server's 5), one Tune iteration per evaluation, and checkpoints there. `hyperparams`,
    `env_params`, `seed`, `stop_score` and `labels` are those of every trial's job; the trial's
    config overrides `hyperparams` (and ``seed``). `keep_checkpoints` is how many checkpoints
    each job keeps besides its best: enough that the one a trial saved still exists when
    another trial restores it. PBT clones a top trial's latest saved checkpoint, up to its
    `perturbation_interval` old, and a job trains on while Tune handles its results, so a job
    that evaluates faster than Tune keeps up with is further ahead still; a restore of a
    checkpoint already deleted fails naming the ones kept.

    `replay_buffer` (default on): a restored trial of an off-policy algorithm takes its
    source's replay buffer too, so the fork continues that run, the critic with the data it
    was fitted on, instead of stalling until a fresh buffer holds `learning_starts`
    transitions; the copy stays on the server. Turn it off when the trials search over
    ``buffer_size`` (taking a buffer needs the source's size).

    `address` None means ``$DOJO_ADDRESS`` of the Ray worker running the trial (else
    127.0.0.1:50051); `token`, the servers' bearer token, None means ``$DOJO_TOKEN`` of that
    worker (none if unset). `name` is the trainable's, which Tune's trial names start with.
    """
    if eval_every_steps <= 0:
        raise ValueError("eval_every_steps must be > 0: each Tune iteration ends at an evaluation")
    if total_steps < eval_every_steps:
        raise ValueError(
            f"total_steps {total_steps} is less than eval_every_steps {eval_every_steps}: "
            "no trial would ever report"
        )
    if keep_checkpoints < 1:
        raise ValueError("keep_checkpoints must be >= 1: restores need older checkpoints")
    spec = JobSpec(
        algo=algo,
        env=env,
        total_steps=int(total_steps),
        seed=int(seed),
        hyperparams=dict(hyperparams or {}),
        env_params=dict(env_params or {}),
        stop_score=stop_score,
        labels=dict(labels or {}),
        eval_every_steps=int(eval_every_steps),
        eval_episodes=int(eval_episodes),
        checkpoint_every_steps=int(eval_every_steps),
        keep_checkpoints=int(keep_checkpoints),
    )
    attributes = {
        "base_spec": spec,
        "address": address,
        "token": token,
        "replay_buffer": replay_buffer,
        "__doc__": f"Tune trials of {algo} on {env} as dojo jobs ({total_steps} steps each).",
    }
    return type(name, (DojoTrainable,), attributes)


@dataclass(frozen=True)
class BestTrial:
    """The best trial of a Tune run: its config, its score and where its last job ran."""

    trial_id: str
    config: dict[str, Any]
    metric: str
    score: float
    """The trial's last reported value of `metric`."""
    steps: int
    job_id: str
    address: str

    def __str__(self) -> str:
        values = ", ".join(f"{k}={format_value(v)}" for k, v in sorted(self.config.items()))
        return (
            f"best trial {self.trial_id}: {self.metric} {self.score:.2f} at {self.steps} steps "
            f"({self.job_id} on {self.address}) with {values or 'the base hyperparameters'}"
        )


def best_trial(results: Any, metric: str = "eval_mean_return", mode: str = "max") -> BestTrial:
    """The best trial of a ``tune.ResultGrid`` (what ``Tuner.fit()`` returns) by the last
    reported `metric`, `mode` "max" or "min"; raises DojoTrialError when no trial reported it."""
    try:
        result = results.get_best_result(metric=metric, mode=mode, scope="last")
    except RuntimeError as e:
        raise DojoTrialError(f"no trial reported {metric}: {e}") from None
    m = result.metrics
    return BestTrial(
        trial_id=m.get("trial_id", ""),
        config=dict(result.config or {}),
        metric=metric,
        score=m[metric],
        steps=m.get("steps", 0),
        job_id=m.get("job_id", ""),
        address=m.get("address", ""),
    )


__all__ = [
    "BestTrial",
    "CHECKPOINT_FILE",
    "DojoTrainable",
    "DojoTrialError",
    "TRIAL_LABEL",
    "best_trial",
    "dojo_trainable",
]
