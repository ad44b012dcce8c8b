"""Conversions between the generated protobuf messages and the client's dataclasses."""

from __future__ import annotations

import math
from datetime import datetime, timezone
from typing import Any, Mapping

from google.protobuf import json_format, struct_pb2, timestamp_pb2

from ._proto.dojo.v1 import dojo_pb2 as pb
from .types import (
    Algorithm,
    Checkpoint,
    CheckpointEvent,
    EarlyStopProgress,
    Environment,
    Episode,
    EpisodeEvent,
    EvaluationEvent,
    Event,
    Frame,
    InitFrom,
    Job,
    JobSpec,
    JobState,
    Parameter,
    SettingChange,
    Shape,
    Space,
    StateChangeEvent,
    UpdateEvent,
)

_STATE_NAMES: dict[int, JobState] = {
    pb.JOB_STATE_PENDING: JobState.PENDING,
    pb.JOB_STATE_RUNNING: JobState.RUNNING,
    pb.JOB_STATE_PAUSED: JobState.PAUSED,
    pb.JOB_STATE_SUCCEEDED: JobState.SUCCEEDED,
    pb.JOB_STATE_STOPPED: JobState.STOPPED,
    pb.JOB_STATE_FAILED: JobState.FAILED,
}
_STATE_VALUES: dict[JobState, pb.JobState] = {
    JobState.PENDING: pb.JOB_STATE_PENDING,
    JobState.RUNNING: pb.JOB_STATE_RUNNING,
    JobState.PAUSED: pb.JOB_STATE_PAUSED,
    JobState.SUCCEEDED: pb.JOB_STATE_SUCCEEDED,
    JobState.STOPPED: pb.JOB_STATE_STOPPED,
    JobState.FAILED: pb.JOB_STATE_FAILED,
}
_POLICIES: dict[str, pb.PolicyChoice] = {
    "current": pb.POLICY_CHOICE_CURRENT,
    "best": pb.POLICY_CHOICE_BEST,
}


def state_from_proto(value: int) -> JobState:
    """The JobState for a proto enum value."""
    try:
        return _STATE_NAMES[value]
    except KeyError:
        raise ValueError(f"unknown job state {value} from the server") from None


def state_to_proto(state: JobState | str | None) -> pb.JobState:
    """The proto enum value for a state name (any case); None means any state."""
    if state is None:
        return pb.JOB_STATE_UNSPECIFIED
    try:
        return _STATE_VALUES[JobState(str(state).upper())]
    except ValueError:
        allowed = ", ".join(s.value for s in JobState)
        raise ValueError(f"state must be one of {allowed}, not {state!r}") from None


def policy_to_proto(policy: str) -> pb.PolicyChoice:
    """The proto PolicyChoice for ``"current"`` or ``"best"``."""
    try:
        return _POLICIES[policy.lower()]
    except (KeyError, AttributeError):
        raise ValueError(f"policy must be 'current' or 'best', not {policy!r}") from None


_SELECTORS: dict[str, pb.CheckpointSelector] = {
    "latest": pb.CHECKPOINT_SELECTOR_LATEST,
    "best": pb.CHECKPOINT_SELECTOR_BEST,
}


def init_from(value: InitFrom | str) -> InitFrom:
    """An InitFrom as given to `Client.start_job`: itself, or a job id (its latest checkpoint)
    written as `InitFrom.parse` reads it (``"job-3"``, ``"job-3@best"``, ``"job-3@20000"``)."""
    if isinstance(value, InitFrom):
        return value
    if isinstance(value, str):
        return InitFrom.parse(value)
    raise TypeError(f"init_from must be an InitFrom or a job id string, not {value!r}")


def init_from_to_proto(value: InitFrom) -> pb.InitFrom:
    """The proto InitFrom for an InitFrom."""
    msg = pb.InitFrom(job_id=value.job_id, replay_buffer=value.replay_buffer)
    if isinstance(value.checkpoint, int):
        msg.checkpoint = pb.CHECKPOINT_SELECTOR_STEP
        msg.step = value.checkpoint
    else:
        msg.checkpoint = _SELECTORS[value.checkpoint]
    return msg


def init_from_from_proto(msg: pb.InitFrom) -> InitFrom:
    """The InitFrom for a proto one (an unspecified selector is the latest)."""
    checkpoint: str | int
    if msg.checkpoint == pb.CHECKPOINT_SELECTOR_STEP:
        checkpoint = msg.step
    elif msg.checkpoint == pb.CHECKPOINT_SELECTOR_BEST:
        checkpoint = "best"
    elif msg.checkpoint in (pb.CHECKPOINT_SELECTOR_LATEST, pb.CHECKPOINT_SELECTOR_UNSPECIFIED):
        checkpoint = "latest"
    else:
        raise ValueError(f"unknown checkpoint selector {msg.checkpoint} from the server")
    return InitFrom(msg.job_id, checkpoint, msg.replay_buffer)


def to_value(value: Any) -> struct_pb2.Value:
    """A google.protobuf.Value holding a JSON-like value (numbers, str, bool, lists, dicts)."""
    holder = struct_pb2.Struct()
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        value = value.tolist()
    if isinstance(value, tuple):
        value = list(value)
    holder.update({"v": value})
    return holder.fields["v"]


def _integral(value: Any) -> Any:
    """JSON numbers arrive as floats; gives ints back where the float is a whole number."""
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    if isinstance(value, list):
        return [_integral(v) for v in value]
    if isinstance(value, dict):
        return {k: _integral(v) for k, v in value.items()}
    return value


def value_map(values: Mapping[str, struct_pb2.Value]) -> dict[str, Any]:
    """A proto map<string, Value> as a plain dict."""
    return {k: _integral(json_format.MessageToDict(v)) for k, v in values.items()}


def struct_dict(struct: struct_pb2.Struct) -> dict[str, Any]:
    """A google.protobuf.Struct as a plain dict."""
    return {k: _integral(v) for k, v in json_format.MessageToDict(struct).items()}


def timestamp(ts: timestamp_pb2.Timestamp, present: bool = True) -> datetime | None:
    """A timezone-aware UTC datetime, or None for an unset timestamp."""
    if not present or (ts.seconds == 0 and ts.nanos == 0):
        return None
    return datetime.fromtimestamp(ts.seconds + ts.nanos / 1e9, tz=timezone.utc)


def spec_to_proto(spec: JobSpec) -> pb.JobSpec:
    """The proto JobSpec for a JobSpec."""
    msg = pb.JobSpec(
        name=spec.name,
        labels=dict(spec.labels),
        env_id=spec.env,
        algo=spec.algo,
        seed=spec.seed,
        total_steps=spec.total_steps,
        eval_every_steps=spec.eval_every_steps,
        eval_episodes=spec.eval_episodes,
        checkpoint_every_steps=spec.checkpoint_every_steps,
        patience=spec.patience,
        min_delta=float(spec.min_delta),
        patience_warmup_evals=spec.patience_warmup_evals,
        keep_checkpoints=spec.keep_checkpoints,
    )
    for key, value in spec.hyperparams.items():
        msg.hyperparams[key].CopyFrom(to_value(value))
    for key, value in spec.env_params.items():
        msg.env_params[key].CopyFrom(to_value(value))
    if spec.stop_score is not None:
        msg.stop_score = float(spec.stop_score)
    if spec.init_from is not None:
        msg.init_from.CopyFrom(init_from_to_proto(spec.init_from))
    return msg


def spec_from_proto(msg: pb.JobSpec) -> JobSpec:
    """The JobSpec for a proto JobSpec."""
    return JobSpec(
        algo=msg.algo,
        env=msg.env_id,
        total_steps=msg.total_steps,
        seed=msg.seed,
        hyperparams=value_map(msg.hyperparams),
        env_params=value_map(msg.env_params),
        stop_score=msg.stop_score if msg.HasField("stop_score") else None,
        name=msg.name,
        labels=dict(msg.labels),
        eval_every_steps=msg.eval_every_steps,
        eval_episodes=msg.eval_episodes,
        checkpoint_every_steps=msg.checkpoint_every_steps,
        patience=msg.patience,
        min_delta=msg.min_delta,
        patience_warmup_evals=msg.patience_warmup_evals,
        keep_checkpoints=msg.keep_checkpoints,
        init_from=init_from_from_proto(msg.init_from) if msg.HasField("init_from") else None,
    )


def early_stop(msg: pb.EarlyStopProgress) -> EarlyStopProgress:
    """The EarlyStopProgress for a proto one."""
    return EarlyStopProgress(
        evaluations=msg.evaluations,
        without_improvement=msg.without_improvement,
        reference_mean_return=msg.reference_mean_return
        if msg.HasField("reference_mean_return")
        else None,
        reference_step=msg.reference_step,
    )


def checkpoint(msg: pb.Checkpoint) -> Checkpoint:
    """The Checkpoint for a proto one."""
    return Checkpoint(
        total_steps=msg.total_steps,
        time=timestamp(msg.time, msg.HasField("time")),
        latest=msg.latest,
        best=msg.best,
        eval_mean_return=msg.eval_mean_return if msg.HasField("eval_mean_return") else None,
        bytes=msg.bytes,
    )


def evaluation(
    msg: pb.EvaluationEvent, sequence: int = 0, time: datetime | None = None
) -> EvaluationEvent:
    """The EvaluationEvent for a proto one."""
    return EvaluationEvent(
        total_steps=msg.total_steps,
        episodes=msg.episodes,
        mean_return=msg.mean_return,
        std_return=msg.std_return,
        success_rate=msg.success_rate if msg.HasField("success_rate") else None,
        sequence=sequence,
        time=time,
    )


def job(msg: pb.Job) -> Job:
    """The Job for a proto Job."""
    return Job(
        job_id=msg.job_id,
        spec=spec_from_proto(msg.spec),
        state=state_from_proto(msg.state),
        reason=msg.reason,
        hyperparams=struct_dict(msg.resolved_hyperparams),
        steps_done=msg.steps_done,
        episodes_done=msg.episodes_done,
        mean_100=msg.mean_100 if msg.HasField("mean_100") else None,
        best_return=msg.best_return if msg.HasField("best_return") else None,
        last_evaluation=evaluation(msg.last_evaluation)
        if msg.HasField("last_evaluation")
        else None,
        checkpoint_step=msg.checkpoint_step,
        memory_bytes=msg.memory_bytes,
        created_at=timestamp(msg.created_at, msg.HasField("created_at")),
        started_at=timestamp(msg.started_at, msg.HasField("started_at")),
        ended_at=timestamp(msg.ended_at, msg.HasField("ended_at")),
        early_stop=early_stop(msg.early_stop) if msg.HasField("early_stop") else None,
        init_from_step=msg.init_from_step,
    )


def event(msg: pb.MetricEvent) -> Event:
    """The typed event for a proto MetricEvent."""
    seq = msg.sequence
    time = timestamp(msg.time, msg.HasField("time"))
    kind = msg.WhichOneof("event")
    if kind == "episode":
        e = msg.episode
        return EpisodeEvent(
            sequence=seq,
            time=time,
            episode=e.episode,
            total_steps=e.total_steps,
            episode_return=e.episode_return,
            length=e.length,
            mean_100=e.mean_100,
            best_return=e.best_return,
            success=e.success if e.HasField("success") else None,
            steps_per_sec=e.steps_per_sec,
            losses=dict(e.losses),
        )
    if kind == "evaluation":
        return evaluation(msg.evaluation, seq, time)
    if kind == "checkpoint":
        c = msg.checkpoint
        return CheckpointEvent(
            sequence=seq, time=time, total_steps=c.total_steps, episodes=c.episodes, bytes=c.bytes
        )
    if kind == "state_change":
        s = msg.state_change
        return StateChangeEvent(
            sequence=seq, time=time, state=state_from_proto(s.state), reason=s.reason
        )
    if kind == "update":
        u = msg.update
        changes = [
            SettingChange(
                name=c.name,
                old_value=_integral(json_format.MessageToDict(c.old_value)),
                new_value=_integral(json_format.MessageToDict(c.new_value)),
            )
            for c in u.changes
        ]
        return UpdateEvent(
            sequence=seq, time=time, total_steps=u.total_steps, changes=changes, summary=u.summary
        )
    raise ValueError(f"metric event {seq} has no known payload ({kind!r})")


def space(msg: pb.Space) -> Space:
    """The Space for a proto Space."""
    n = msg.n if msg.HasField("n") else None
    return Space(shape=list(msg.shape), low=list(msg.low), high=list(msg.high), n=n)


def parameter(msg: pb.Parameter) -> Parameter:
    """The Parameter for a proto Parameter."""
    kind = msg.WhichOneof("kind") or ""
    name, doc, allowed = msg.name, msg.doc, msg.allowed
    if kind == "float":
        f = msg.float
        return Parameter(name, doc, allowed, kind, f.default, min=f.min, max=f.max)
    if kind == "int":
        i = getattr(msg, "int")  # noqa: B009 - `msg.int` reads as the builtin to linters
        return Parameter(name, doc, allowed, kind, i.default, min=i.min, max=i.max)
    if kind == "bool":
        b = getattr(msg, "bool")  # noqa: B009
        return Parameter(name, doc, allowed, kind, b.default)
    if kind == "choice":
        c = msg.choice
        return Parameter(name, doc, allowed, kind, c.default, options=list(c.options))
    return Parameter(name, doc, allowed, kind, None)


def environment(msg: pb.Environment) -> Environment:
    """The Environment for a proto Environment."""
    return Environment(
        id=msg.id,
        summary=msg.summary,
        observation_space=space(msg.observation_space),
        action_space=space(msg.action_space),
        max_episode_steps=msg.max_episode_steps if msg.HasField("max_episode_steps") else None,
        reward_threshold=msg.reward_threshold if msg.HasField("reward_threshold") else None,
        goal_conditioned=msg.goal_conditioned,
        parameters=[parameter(p) for p in msg.parameters],
    )


def algorithm(msg: pb.Algorithm) -> Algorithm:
    """The Algorithm for a proto Algorithm."""
    return Algorithm(
        name=msg.name,
        summary=msg.summary,
        defaults=struct_dict(msg.defaults),
        presets={p.env_id: struct_dict(p.hyperparams) for p in msg.presets},
    )


def _rgba(packed: int) -> tuple[int, int, int, int]:
    """0xRRGGBBAA as (r, g, b, a)."""
    return ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255, packed & 255)


def frame(f: pb.Frame) -> Frame:
    """A Frame message as a `Frame`."""
    shapes = []
    for s in f.shapes:
        kind = s.WhichOneof("geometry")
        if kind == "polygon":
            xy = list(s.polygon.xy)
            # The server sends whole pairs; an odd trailing value would be dropped.
            points = list(zip(xy[0::2], xy[1::2], strict=False))
            size = 0.0
        elif kind == "circle":
            points, size = [(s.circle.x, s.circle.y)], s.circle.radius
        elif kind == "line":
            points = [(s.line.x0, s.line.y0), (s.line.x1, s.line.y1)]
            size = s.line.width
        else:
            # A shape kind newer than this client: skip it rather than fail the episode.
            continue
        shapes.append(Shape(s.name, _rgba(s.color), kind, points, size))
    return Frame((f.x_min, f.y_min, f.x_max, f.y_max), _rgba(f.background), shapes)


def episode(r: pb.RenderEpisodeResponse) -> Episode:
    """A RenderEpisodeResponse as an `Episode`."""
    dim = max(r.action_dim, 1)
    flat = list(r.actions)
    return Episode(
        env_id=r.env_id,
        frames=[frame(f) for f in r.frames],
        actions=[flat[i : i + dim] for i in range(0, len(flat), dim)],
        rewards=list(r.rewards),
        episode_return=r.episode_return,
        steps=r.steps,
        terminated=r.terminated,
        truncated=r.truncated,
        policy_step=r.policy_step,
        random_policy=r.random_policy,
        dt=r.dt,
        gif=bytes(r.gif),
    )
