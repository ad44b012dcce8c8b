"""`Client`: the dojo.v1 API as Python methods returning dataclasses, dicts and DataFrames."""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import grpc

from . import convert
from ._proto.dojo.v1 import dojo_pb2 as pb
from ._proto.dojo.v1 import dojo_pb2_grpc as pb_grpc
from .errors import DojoError, Unavailable, from_rpc_error
from .frames import episodes_frame
from .types import (
    Algorithm,
    Checkpoint,
    Environment,
    Episode,
    EpisodeEvent,
    Event,
    ExportedOnnx,
    ExportedPolicy,
    InitFrom,
    Job,
    JobSpec,
    JobState,
    StateChangeEvent,
)

#: Where `Client()` and the CLI connect when given no address: $DOJO_ADDRESS or this.
DEFAULT_ADDRESS = "127.0.0.1:50051"


def _channel_options(keepalive: float) -> list[tuple[str, int]]:
    """gRPC channel options: fast reconnects, large messages, and keepalive pings during calls
    so a connection that went silent (no FIN, no RST) is noticed within 2 x `keepalive` s."""
    ms = max(1, int(keepalive * 1000))
    return [
        # Come back quickly after a server restart instead of gRPC's 1 s-120 s backoff.
        ("grpc.initial_reconnect_backoff_ms", 100),
        ("grpc.min_reconnect_backoff_ms", 100),
        ("grpc.max_reconnect_backoff_ms", 1000),
        # Exported policies of large networks exceed the 4 MB default.
        ("grpc.max_receive_message_length", 256 << 20),
        ("grpc.keepalive_time_ms", ms),
        ("grpc.keepalive_timeout_ms", ms),
        # A watch only receives; without this, pings stop after two with no data sent.
        ("grpc.http2.max_pings_without_data", 0),
        ("grpc.http2.min_sent_ping_interval_without_data_ms", ms),
        ("grpc.http2.ping_timeout_ms", ms),
    ]


def default_address() -> str:
    """$DOJO_ADDRESS if set, else 127.0.0.1:50051."""
    return os.environ.get("DOJO_ADDRESS") or DEFAULT_ADDRESS


class Client:
    """A connection to a dojo server.

    `address` is ``HOST:PORT``; `token` is sent as ``authorization: Bearer <token>`` when the
    server was started with ``--token``; `tls` connects over TLS, verifying the server with
    `root_certificates` (PEM bytes) or the system's roots. `timeout` bounds each unary call
    in seconds (None: no bound); `keepalive` is the ping interval, in seconds, that detects a
    connection gone silent during a call (then `watch` reconnects). Every method raises
    `DojoError` (of the subclass for its status code) when the server refuses or cannot be
    reached.

    Use it as a context manager, or call `close()`, to release the connection.
    """

    def __init__(
        self,
        address: str | None = None,
        token: str | None = None,
        tls: bool = False,
        *,
        root_certificates: bytes | None = None,
        timeout: float | None = 120.0,
        keepalive: float = 10.0,
    ) -> None:
        self.address = address or default_address()
        options = _channel_options(keepalive)
        self.timeout = timeout
        if tls:
            creds = grpc.ssl_channel_credentials(root_certificates=root_certificates)
            self._channel = grpc.secure_channel(self.address, creds, options=options)
        else:
            self._channel = grpc.insecure_channel(self.address, options=options)
        self._metadata: tuple[tuple[str, str], ...] = (
            (("authorization", f"Bearer {token}"),) if token else ()
        )
        self._stub = pb_grpc.DojoServiceStub(self._channel)

    # -- plumbing ----------------------------------------------------------------------

    def close(self) -> None:
        """Closes the connection; the client is unusable afterwards."""
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, method: str, request: Any, timeout: float | None = None) -> Any:
        """One unary RPC; gRPC errors become DojoError."""
        try:
            return getattr(self._stub, method)(
                request, timeout=timeout or self.timeout, metadata=self._metadata
            )
        except grpc.RpcError as e:
            raise from_rpc_error(e, method) from None

    # -- jobs ----------------------------------------------------------------------------

    def start_job(
        self,
        algo: str,
        env: str,
        steps: int,
        seed: int | None = None,
        hyperparams: Mapping[str, Any] | None = None,
        env_params: Mapping[str, Any] | None = None,
        stop_score: float | None = None,
        name: str | None = None,
        labels: Mapping[str, str] | None = None,
        *,
        eval_every_steps: int = 0,
        eval_episodes: int = 0,
        checkpoint_every_steps: int = 0,
        patience: int = 0,
        min_delta: float = 0.0,
        patience_warmup_evals: int = 0,
        keep_checkpoints: int = 0,
        init_from: InitFrom | str | None = None,
        request_id: str | None = None,
        retry_for: float = 10.0,
    ) -> Job:
        """Submits a training job and returns it (RUNNING, or PENDING when the server is full).

        `algo` is one of `algorithms()` ("sac", "td3", "ddpg"), `env` one of `environments()`,
        `steps` the budget in environment steps. `hyperparams` override the environment's
        preset and the algorithm's defaults by Stable-Baselines3 name
        (``{"net_arch": [64, 64], "batch_size": 64}``); `env_params` change the physics
        (``{"g": 9.81}``). With `stop_score` the job succeeds once the 100-episode mean
        return reaches it. `seed` None means 0; the same spec and seed give the same run.
        `eval_every_steps` > 0 evaluates deterministically every that many steps
        (`eval_episodes` episodes, 0: 5); `checkpoint_every_steps` 0 means 10000.

        Early stopping: with `patience` (needs `eval_every_steps`), the job succeeds once that
        many evaluations in a row have not beaten the reference mean return (the last
        improving evaluation's) by more than `min_delta`; the first `patience_warmup_evals`
        evaluations never count. `keep_checkpoints` keeps the latest that many checkpoints
        plus the best (0: only the latest); see `list_checkpoints`.

        `init_from` starts from a kept checkpoint of another job of this server instead of
        fresh networks: an `InitFrom` (``InitFrom("job-3", 20_000, replay_buffer=True)``) or a
        job id (``"job-3"``, its latest checkpoint; ``"job-3@best"``, ``"job-3@20000"``). The
        job takes the source's networks, optimiser state, normalisation and step and episode
        counts, so `steps` counts from the source's start and must exceed the checkpoint's
        step; its hyperparameters, environment parameters and seed are its own. It continues
        a finished job for more steps, or forks one with changed hyperparameters (the exploit
        of population-based training). `Job.init_from_step` is the step it started from.
        `request_id` and `retry_for` are as in `submit`.
        """
        spec = JobSpec(
            algo=algo,
            env=env,
            total_steps=int(steps),
            seed=0 if seed is None else int(seed),
            hyperparams=dict(hyperparams or {}),
            env_params=dict(env_params or {}),
            stop_score=stop_score,
            name=name or "",
            labels=dict(labels or {}),
            eval_every_steps=eval_every_steps,
            eval_episodes=eval_episodes,
            checkpoint_every_steps=checkpoint_every_steps,
            patience=patience,
            min_delta=min_delta,
            patience_warmup_evals=patience_warmup_evals,
            keep_checkpoints=keep_checkpoints,
            init_from=None if init_from is None else convert.init_from(init_from),
        )
        return self.submit(spec, request_id=request_id, retry_for=retry_for)

    def submit(self, spec: JobSpec, request_id: str | None = None, retry_for: float = 10.0) -> Job:
        """Submits a job given as a JobSpec (what `start_job` builds from its arguments).

        The call carries an idempotency key, `request_id` (a new UUID unless given): the
        server answers a key it has seen with the job that key created. So when the server
        cannot be reached or is restarting (UNAVAILABLE), which leaves unknown whether the job
        was created, the call is retried with the same key for up to `retry_for` seconds, and
        never creates the job twice. `retry_for=0` raises Unavailable at once.
        """
        request = pb.StartJobRequest(
            spec=convert.spec_to_proto(spec), request_id=request_id or uuid.uuid4().hex
        )
        give_up = time.monotonic() + retry_for
        tries = 0
        while True:
            try:
                return convert.job(self._call("StartJob", request))
            except Unavailable:
                tries += 1
                if time.monotonic() >= give_up:
                    raise
                time.sleep(min(0.05 * tries, 0.5))
                try:
                    grpc.channel_ready_future(self._channel).result(
                        timeout=max(0.0, give_up - time.monotonic())
                    )
                except grpc.FutureTimeoutError:
                    pass

    def get_job(self, job_id: str) -> Job:
        """One job's spec, state and progress."""
        return convert.job(self._call("GetJob", pb.GetJobRequest(job_id=job_id)))

    def list_jobs(
        self,
        state: JobState | str | None = None,
        labels: Mapping[str, str] | None = None,
        limit: int | None = None,
        page_size: int = 1000,
    ) -> list[Job]:
        """Jobs, newest first, in `state` (any when None) carrying all of `labels`.

        Follows the server's pages of `page_size` jobs until done or `limit` jobs were read.
        """
        jobs: list[Job] = []
        token = ""
        while limit is None or len(jobs) < limit:
            size = page_size if limit is None else max(1, min(page_size, limit - len(jobs)))
            request = pb.ListJobsRequest(
                state=convert.state_to_proto(state),
                labels=dict(labels or {}),
                page_size=size,
                page_token=token,
            )
            response = self._call("ListJobs", request)
            jobs.extend(convert.job(j) for j in response.jobs)
            token = response.next_page_token
            if not token:
                break
        return jobs if limit is None else jobs[:limit]

    def stop_job(self, job_id: str) -> Job:
        """Stops a PENDING or RUNNING job (a running one checkpoints first); returns it STOPPED.

        An ended job raises FailedPrecondition.
        """
        timeout = None if self.timeout is None else max(self.timeout, 90.0)
        return convert.job(self._call("StopJob", pb.StopJobRequest(job_id=job_id), timeout))

    def pause_job(self, job_id: str) -> Job:
        """Pauses a RUNNING or PENDING job: it checkpoints, frees its slot and becomes PAUSED.

        Returns the job once PAUSED (or still RUNNING with the pause under way after 30 s); a
        PAUSED job is returned as it is, an ended one raises FailedPrecondition.
        """
        timeout = None if self.timeout is None else max(self.timeout, 90.0)
        return convert.job(self._call("PauseJob", pb.PauseJobRequest(job_id=job_id), timeout))

    def resume_job(self, job_id: str) -> Job:
        """Queues a PAUSED job again; it continues from its checkpoint exactly where it paused.

        A PENDING or RUNNING job is returned as it is; an ended one, or one still pausing,
        raises FailedPrecondition.
        """
        return convert.job(self._call("ResumeJob", pb.ResumeJobRequest(job_id=job_id)))

    def update_job(
        self,
        job_id: str,
        total_steps: int | None = None,
        stop_score: float | None = None,
        hyperparams: Mapping[str, Any] | None = None,
        *,
        clear_stop_score: bool = False,
        eval_every_steps: int | None = None,
        eval_episodes: int | None = None,
    ) -> Job:
        """Changes a PENDING, RUNNING or PAUSED job's settings; returns it with the new spec.

        `total_steps` extends or shortens the budget (at or below the steps done, the job
        ends SUCCEEDED after its current unit); `stop_score` sets the stop score and
        `clear_stop_score=True` removes it; `eval_every_steps` and `eval_episodes` change
        the evaluations. `hyperparams` takes those the algorithm can change mid-run, by
        Stable-Baselines3 name (``{"learning_rate": 3e-4, "tau": 0.01}``; PPO's
        ``{"clip_range": "lin_0.1", "n_epochs": 5}``): any other raises InvalidArgument
        listing them. A running job puts the change in force after its current learner unit,
        a paused one when resumed; the stream then has an UpdateEvent. An ended job raises
        FailedPrecondition. The change is stored on the server before this returns.
        """
        request = pb.UpdateJobRequest(
            job_id=job_id,
            clear_stop_score=clear_stop_score,
            hyperparams={k: convert.to_value(v) for k, v in (hyperparams or {}).items()},
        )
        if total_steps is not None:
            request.total_steps = int(total_steps)
        if stop_score is not None:
            request.stop_score = float(stop_score)
        if eval_every_steps is not None:
            request.eval_every_steps = int(eval_every_steps)
        if eval_episodes is not None:
            request.eval_episodes = int(eval_episodes)
        return convert.job(self._call("UpdateJob", request))

    def list_checkpoints(self, job_id: str) -> list[Checkpoint]:
        """The checkpoints the job keeps on the server, oldest first: each one's step, time,
        size, whether it is the latest and/or the best, and the evaluation mean at its step.
        """
        response = self._call("ListCheckpoints", pb.ListCheckpointsRequest(job_id=job_id))
        return [convert.checkpoint(c) for c in response.checkpoints]

    # -- metrics -------------------------------------------------------------------------

    def watch(
        self,
        job_id: str,
        from_episode: int = 0,
        *,
        reconnect: bool = True,
        reconnect_timeout: float = 60.0,
        timeout: float | None = None,
    ) -> Iterator[Event]:
        """Yields a job's events from episode `from_episode` on (0: its whole history), live.

        Events are EpisodeEvent, EvaluationEvent, CheckpointEvent and StateChangeEvent, in
        sequence order with no gap or duplicate; the iterator ends after the job's final
        state change. If the connection is lost (or the server restarts) after the stream
        was opened, it reconnects, waiting up to `reconnect_timeout` seconds for the server,
        and resumes after the last event seen; with `reconnect=False` it raises Unavailable
        instead. A server that cannot be reached at the start raises Unavailable at once.
        `timeout` bounds the whole watch: past it, TimeoutError.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        last_sequence = 0
        lost_since: float | None = None
        retries = 0
        opened = False  # whether any attempt got the server's response headers
        while True:
            if lost_since is not None:
                # Pause a little between tries: a server that is shutting down still accepts
                # streams for a moment and ends them at once.
                time.sleep(min(0.05 * retries, 1.0))
                self._await_server(lost_since + reconnect_timeout, deadline)
            request = pb.StreamMetricsRequest(
                job_id=job_id, from_episode=from_episode, after_sequence=last_sequence
            )
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            call = self._stub.StreamMetrics(request, timeout=remaining, metadata=self._metadata)
            try:
                call.initial_metadata()  # returns once the stream is open, or has failed
                if not call.done() or call.code() == grpc.StatusCode.OK:
                    opened = True
                for msg in call:
                    event = convert.event(msg)
                    last_sequence = event.sequence
                    lost_since, retries = None, 0
                    yield event
                    if isinstance(event, StateChangeEvent) and event.state.ended:
                        return
            except grpc.RpcError as e:
                if e.code() == grpc.StatusCode.DEADLINE_EXCEEDED and deadline is not None:
                    raise TimeoutError(f"watching {job_id}: no end within {timeout} s") from None
                if not (reconnect and opened) or e.code() != grpc.StatusCode.UNAVAILABLE:
                    raise from_rpc_error(e, "StreamMetrics") from None
            finally:
                call.cancel()
            # Lost the connection, or the stream ended before the job did (server shutdown).
            if not reconnect:
                raise Unavailable(
                    grpc.StatusCode.UNAVAILABLE,
                    f"the stream of {job_id} ended before the job did",
                    "StreamMetrics",
                )
            if lost_since is None:
                lost_since = time.monotonic()
            retries += 1

    def _await_server(self, give_up: float, deadline: float | None) -> None:
        """Blocks until the channel is connected again, or raises Unavailable/TimeoutError."""
        limit = give_up if deadline is None else min(give_up, deadline)
        try:
            grpc.channel_ready_future(self._channel).result(
                timeout=max(0.0, limit - time.monotonic())
            )
        except grpc.FutureTimeoutError:
            if deadline is not None and deadline <= give_up:
                raise TimeoutError("watch timed out while the server was unreachable") from None
            raise Unavailable(
                grpc.StatusCode.UNAVAILABLE,
                f"lost the connection to {self.address} and could not reconnect",
                "StreamMetrics",
            ) from None

    def wait(self, job_id: str, timeout: float | None = None) -> Job:
        """Blocks until the job ends (riding out connection loss) and returns it.

        Raises TimeoutError after `timeout` seconds. Look at the returned job's `state`:
        waiting succeeds for FAILED jobs too.
        """
        job = self.get_job(job_id)
        if not job.ended:
            # Start after the episodes already done: only what happens from now on is sent.
            for _ in self.watch(job_id, from_episode=job.episodes_done + 1, timeout=timeout):
                pass
        return self.get_job(job_id)

    def episodes(self, job_id: str) -> list[EpisodeEvent]:
        """The job's finished episodes so far (all of them once it has ended), in order."""
        job = self.get_job(job_id)
        target = job.episodes_done
        out: list[EpisodeEvent] = []
        if target == 0 and not job.ended:
            return out
        call = self._stub.StreamMetrics(
            pb.StreamMetricsRequest(job_id=job_id), timeout=self.timeout, metadata=self._metadata
        )
        try:
            for msg in call:
                event = convert.event(msg)
                if isinstance(event, EpisodeEvent):
                    out.append(event)
                    if not job.ended and event.episode >= target:
                        break
        except grpc.RpcError as e:
            raise from_rpc_error(e, "StreamMetrics") from None
        finally:
            call.cancel()
        return out

    def metrics(self, job_id: str, as_frame: bool | None = None) -> Any:
        """The job's episodes so far as a pandas DataFrame, one row per episode.

        Columns: episode, total_steps, episode_return, length, mean_100, best_return,
        success, steps_per_sec, time, sequence, then one per loss/statistic key
        ("losses/qf1_loss", ...). Without pandas (or with ``as_frame=False``) the same rows
        come back as a list of dicts.
        """
        return episodes_frame(self.episodes(job_id), as_frame)

    # -- policies ------------------------------------------------------------------------

    def act(
        self,
        job_id: str,
        observation: Sequence[float],
        *,
        policy: str = "current",
        stochastic: bool = False,
        seed: int = 0,
    ) -> list[float] | int:
        """The action the job's policy takes for one observation, in the environment's units.

        For a discrete action space it is the action's index, an `int` (what
        ``gymnasium.Env.step`` takes there); otherwise a list of floats. `policy` is
        "current" (refreshed at every episode end) or "best"; `stochastic` samples the
        policy's distribution (SAC's, PPO's Gaussian, A2C's categorical; noise seeded by
        `seed`) instead of its deterministic action.
        """
        obs = observation.tolist() if hasattr(observation, "tolist") else observation
        request = pb.ActRequest(
            job_id=job_id,
            observation=[float(x) for x in obs],
            policy=convert.policy_to_proto(policy),
            stochastic=stochastic,
            seed=seed,
        )
        response = self._call("Act", request)
        if response.HasField("index"):
            return response.index
        return list(response.action)

    def export_policy(
        self, job_id: str, path: str | os.PathLike[str], *, policy: str = "current"
    ) -> ExportedPolicy:
        """Writes the job's policy: safetensors weights to `path`, its JSON description beside
        it (`path` with the suffix ``.json``). Returns both paths and the parsed description.

        The weights are a PyTorch ``nn.Sequential`` state_dict ("0.weight", "0.bias", ...);
        the description's "module" is that Sequential's repr and "output"/"action_scaling"
        say how to turn its output into an action.
        """
        weights_path = Path(path)
        description_path = weights_path.with_suffix(".json")
        if description_path == weights_path:
            raise ValueError(f"{path}: give the weights file, e.g. policy.safetensors")
        request = pb.ExportPolicyRequest(job_id=job_id, policy=convert.policy_to_proto(policy))
        response = self._call("ExportPolicy", request)
        description = json.loads(response.description_json)
        weights_path.parent.mkdir(parents=True, exist_ok=True)
        weights_path.write_bytes(response.safetensors)
        description_path.write_text(json.dumps(description, indent=2) + "\n")
        return ExportedPolicy(
            safetensors_path=str(weights_path),
            description_path=str(description_path),
            description=description,
            policy_step=response.policy_step,
        )

    def export_onnx(
        self, job_id: str, path: str | os.PathLike[str], *, policy: str = "current"
    ) -> ExportedOnnx:
        """Writes the job's deterministic policy to `path` as an ONNX model (opset 17) with
        the observation normalisation, the squashing and the scaling to the action box inside.

        Input ``observation`` ``[batch, observation_dim]`` float32, output ``action``
        ``[batch, action_dim]`` float32 in environment units: what `act` returns with
        ``stochastic=False``. ``onnxruntime.InferenceSession(path)`` runs it as it is.
        """
        request = pb.ExportPolicyRequest(
            job_id=job_id,
            policy=convert.policy_to_proto(policy),
            format=pb.EXPORT_FORMAT_ONNX,
        )
        response = self._call("ExportPolicy", request)
        model_path = Path(path)
        model_path.parent.mkdir(parents=True, exist_ok=True)
        model_path.write_bytes(response.onnx)
        return ExportedOnnx(
            path=str(model_path),
            description=json.loads(response.description_json),
            policy_step=response.policy_step,
        )

    def render(
        self,
        job_id: str,
        *,
        policy: str = "current",
        seed: int = 0,
        gif: bool = False,
        max_steps: int = 0,
        random_policy: bool = False,
        width: int = 0,
    ) -> Episode:
        """Plays one episode of the job's policy (deterministic actions) from `seed` in a fresh
        copy of its environment and returns its frames, actions, rewards and return.

        `policy` is "current" or "best"; `random_policy` acts uniformly at random instead, as
        happens anyway while the job has no policy yet (``Episode.random_policy`` says which
        acted). `max_steps` 0 plays to the environment's time limit (at most 10000 steps).
        With `gif` the server draws the episode as an animated GIF `width` pixels wide (0: 400)
        into ``Episode.gif`` instead of returning frames; in Jupyter,
        ``IPython.display.Image(data=episode.gif)`` shows it.
        """
        request = pb.RenderEpisodeRequest(
            job_id=job_id,
            policy=convert.policy_to_proto(policy),
            random_policy=random_policy,
            seed=seed,
            format=pb.RENDER_FORMAT_GIF if gif else pb.RENDER_FORMAT_FRAMES,
            max_steps=max_steps,
            width=width,
        )
        return convert.episode(self._call("RenderEpisode", request))

    # -- catalogue -----------------------------------------------------------------------

    def environments(self) -> list[Environment]:
        """The server's environments with spaces and parameters (defaults and ranges)."""
        response = self._call("ListEnvironments", pb.ListEnvironmentsRequest())
        return [convert.environment(e) for e in response.environments]

    def algorithms(self) -> list[Algorithm]:
        """The server's algorithms with every hyperparameter default and the zoo presets."""
        response = self._call("ListAlgorithms", pb.ListAlgorithmsRequest())
        return [convert.algorithm(a) for a in response.algorithms]


__all__ = ["Client", "DEFAULT_ADDRESS", "DojoError", "default_address"]
