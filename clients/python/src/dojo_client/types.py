"""The client's result types: plain dataclasses (``dataclasses.asdict`` gives dicts)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Union


class JobState(str, enum.Enum):
    """Where a job is in its life; equal to its name (``JobState.RUNNING == "RUNNING"``)."""

    PENDING = "PENDING"
    RUNNING = "RUNNING"
    PAUSED = "PAUSED"
    SUCCEEDED = "SUCCEEDED"
    STOPPED = "STOPPED"
    FAILED = "FAILED"

    @property
    def ended(self) -> bool:
        """Whether this is one of the three final states."""
        return self in (JobState.SUCCEEDED, JobState.STOPPED, JobState.FAILED)

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class JobSpec:
    """What a job trains, as submitted (`env_params` and `hyperparams` are overrides only)."""

    algo: str
    env: str
    total_steps: int
    seed: int = 0
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env_params: dict[str, Any] = field(default_factory=dict)
    stop_score: float | None = None
    name: str = ""
    labels: dict[str, str] = field(default_factory=dict)
    eval_every_steps: int = 0
    eval_episodes: int = 0
    checkpoint_every_steps: int = 0
    patience: int = 0
    """Early stopping: end SUCCEEDED after this many evaluations in a row without improvement
    (0: off; needs `eval_every_steps`)."""
    min_delta: float = 0.0
    """An evaluation improves when its mean return beats the reference by more than this."""
    patience_warmup_evals: int = 0
    """Evaluations at the start that never count against `patience`."""
    keep_checkpoints: int = 0
    """Keep the latest this many checkpoints plus the best (0: only the latest)."""


@dataclass(frozen=True)
class EarlyStopProgress:
    """Where a job's early stopping stands (`Job.early_stop`, when its spec has `patience`)."""

    evaluations: int
    without_improvement: int
    """Evaluations in a row without improvement; the job ends when this reaches `patience`."""
    reference_mean_return: float | None
    """Mean return of the last improving evaluation (None before the first evaluation)."""
    reference_step: int


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint a job keeps on the server (`Client.list_checkpoints`)."""

    total_steps: int
    time: datetime | None
    latest: bool
    """The one a restart or a resume continues from."""
    best: bool
    """Holds the job's best evaluation (the first of the highest mean return)."""
    eval_mean_return: float | None
    """Mean return of the evaluation at its step, if one ran there."""
    bytes: int


@dataclass(frozen=True)
class EvaluationEvent:
    """A deterministic evaluation (`sequence` and `time` are 0/None in `Job.last_evaluation`)."""

    total_steps: int
    episodes: int
    mean_return: float
    std_return: float
    success_rate: float | None = None
    sequence: int = 0
    time: datetime | None = None


@dataclass(frozen=True)
class Job:
    """A job's spec, state and progress, as GetJob returns it."""

    job_id: str
    spec: JobSpec
    state: JobState
    reason: str
    hyperparams: dict[str, Any]
    """Every hyperparameter with the value the run uses (defaults, preset, overrides)."""
    steps_done: int
    episodes_done: int
    mean_100: float | None
    best_return: float | None
    last_evaluation: EvaluationEvent | None
    checkpoint_step: int
    memory_bytes: int
    """Estimated bytes the job takes while running (buffer, networks, optimiser state)."""
    created_at: datetime | None
    started_at: datetime | None
    ended_at: datetime | None
    early_stop: EarlyStopProgress | None = None
    """Early stopping's count, when the spec has `patience`."""

    @property
    def ended(self) -> bool:
        """Whether the job is SUCCEEDED, STOPPED or FAILED."""
        return self.state.ended


@dataclass(frozen=True)
class EpisodeEvent:
    """A finished training episode. `losses` uses CleanRL keys (``"losses/qf1_loss"``)."""

    sequence: int
    time: datetime | None
    episode: int
    total_steps: int
    episode_return: float
    length: int
    mean_100: float
    best_return: float
    success: bool | None
    steps_per_sec: float
    losses: dict[str, float]


@dataclass(frozen=True)
class CheckpointEvent:
    """A checkpoint written on the server."""

    sequence: int
    time: datetime | None
    total_steps: int
    episodes: int
    bytes: int


@dataclass(frozen=True)
class StateChangeEvent:
    """The job changed state, or resumed after a server restart (`reason` says which)."""

    sequence: int
    time: datetime | None
    state: JobState
    reason: str


@dataclass(frozen=True)
class SettingChange:
    """One setting an UpdateJob changed: a hyperparameter or a job setting (`total_steps`)."""

    name: str
    old_value: Any
    new_value: Any


@dataclass(frozen=True)
class UpdateEvent:
    """An UpdateJob took effect: from step `total_steps` on, the job runs with `changes`."""

    sequence: int
    time: datetime | None
    total_steps: int
    changes: list[SettingChange]
    summary: str
    """In words: "hyperparameters changed at step 4000: learning_rate 0.001 -> 0.0003"."""


#: Any event `Client.watch` yields.
Event = Union[EpisodeEvent, EvaluationEvent, CheckpointEvent, StateChangeEvent, UpdateEvent]


@dataclass(frozen=True)
class Space:
    """A one-dimensional Box space; bounds may be +-inf."""

    shape: list[int]
    low: list[float]
    high: list[float]


@dataclass(frozen=True)
class Parameter:
    """An environment parameter a job can set: `kind` is float, int, bool or choice."""

    name: str
    doc: str
    allowed: str
    kind: str
    default: Any
    min: float | int | None = None
    max: float | int | None = None
    options: list[str] | None = None


@dataclass(frozen=True)
class Environment:
    """An environment with its spaces (at default parameters) and its parameters."""

    id: str
    summary: str
    observation_space: Space
    action_space: Space
    max_episode_steps: int | None
    reward_threshold: float | None
    goal_conditioned: bool
    parameters: list[Parameter]


@dataclass(frozen=True)
class Algorithm:
    """An algorithm with every hyperparameter's default and the per-environment presets."""

    name: str
    summary: str
    defaults: dict[str, Any]
    presets: dict[str, dict[str, Any]]
    """Environment id -> the rl-baselines3-zoo overrides for it."""


@dataclass(frozen=True)
class ExportedPolicy:
    """Where `Client.export_policy` wrote a policy, and its description."""

    safetensors_path: str
    description_path: str
    description: dict[str, Any]
    """The JSON description: algo, env_id, head, module, layers, action_space, output, ..."""
    policy_step: int
