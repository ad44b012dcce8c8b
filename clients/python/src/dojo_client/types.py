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


#: The checkpoints `InitFrom.checkpoint` can name besides a step.
CHECKPOINT_NAMES = ("latest", "best")


@dataclass(frozen=True)
class InitFrom:
    """Where a new job starts from: a kept checkpoint of another job of the same server.

    The new job takes the source's networks, optimiser states, observation normalisation and
    step and episode counts (with `replay_buffer`, also its replay buffer); its
    hyperparameters, environment parameters, seed and budget are its own. `checkpoint` is
    ``"latest"``, ``"best"`` (needs the source's ``keep_checkpoints``) or the step of a kept
    checkpoint (see `Client.list_checkpoints`).
    """

    job_id: str
    checkpoint: str | int = "latest"
    replay_buffer: bool = False
    """Also take the replay buffer (off-policy algorithms; the buffer_size must be the same)."""

    def __post_init__(self) -> None:
        if not isinstance(self.job_id, str) or not self.job_id:
            raise ValueError(
                f"init_from: job_id must be a job id like 'job-1', not {self.job_id!r}"
            )
        c = self.checkpoint
        if isinstance(c, bool) or not (c in CHECKPOINT_NAMES or (isinstance(c, int) and c > 0)):
            raise ValueError(
                "init_from: checkpoint must be 'latest', 'best' or the step of a kept "
                f"checkpoint (a whole number > 0), not {c!r}"
            )

    @classmethod
    def parse(cls, text: str, replay_buffer: bool = False) -> "InitFrom":
        """``JOB``, ``JOB@latest``, ``JOB@best`` or ``JOB@STEP`` (``job-3@20000``)."""
        hint = "write JOB, JOB@latest, JOB@best or JOB@STEP"
        job_id, sep, which = text.strip().partition("@")
        if sep and not which:
            raise ValueError(f"init_from: {text!r} names no checkpoint after '@' ({hint})")
        checkpoint: str | int = "latest"
        if which:
            checkpoint = int(which) if which.isdigit() else which.lower()
        try:
            return cls(job_id, checkpoint, replay_buffer)
        except ValueError as e:
            raise ValueError(f"{e} (in {text!r}; {hint})") from None

    def __str__(self) -> str:
        return f"{self.job_id}@{self.checkpoint}"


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
    init_from: InitFrom | None = None
    """Start from a checkpoint of another job of the server (None: fresh networks)."""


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
    init_from_step: int = 0
    """With `spec.init_from`: the step of the checkpoint the job started from (0 otherwise)."""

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
    """A one-dimensional Box space (bounds may be +-inf), or Gymnasium's Discrete(n).

    A discrete space has `n` set, shape ``[1]`` and bounds ``[0]``, ``[n - 1]``: its action
    is one of the integers 0 to n - 1.
    """

    shape: list[int]
    low: list[float]
    high: list[float]
    n: int | None = None

    @property
    def discrete(self) -> bool:
        """Whether this is a discrete space."""
        return self.n is not None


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
class ExportedOnnx:
    """Where `Client.export_onnx` wrote a policy as an ONNX model, and its description."""

    path: str
    description: dict[str, Any]
    """The JSON description (as for safetensors): algo, env_id, head, action_space, ..."""
    policy_step: int
    """Training step of the exported policy."""


@dataclass(frozen=True)
class Shape:
    """One coloured shape of a `Frame`, in world coordinates (y up)."""

    name: str
    """What it shows: "rod", "cart", "hull", "gripper_side", ..."""
    color: tuple[int, int, int, int]
    """RGBA, 0-255 each (the fill, or a line's stroke)."""
    kind: str
    """"polygon", "circle" or "line"."""
    points: list[tuple[float, float]]
    """A polygon's corners; a circle's centre; a line's two ends."""
    size: float = 0.0
    """A circle's radius or a line's width (world units); 0 for a polygon."""


@dataclass(frozen=True)
class Frame:
    """A picture of one state: `shapes` drawn in order over `background`, the world rectangle
    ``view`` = (x_min, y_min, x_max, y_max) in view."""

    view: tuple[float, float, float, float]
    background: tuple[int, int, int, int]
    shapes: list[Shape]

    def find(self, name: str) -> Shape | None:
        """The first shape called `name`."""
        return next((s for s in self.shapes if s.name == name), None)


@dataclass(frozen=True)
class Episode:
    """One episode `Client.render` played: what was seen, done and earned."""

    env_id: str
    frames: list[Frame]
    """``steps + 1`` pictures: after the reset, then after each step (empty for a GIF)."""
    actions: list[list[float]]
    """One action per step, in the environment's units."""
    rewards: list[float]
    episode_return: float
    """The sum of `rewards`."""
    steps: int
    terminated: bool
    truncated: bool
    """Cut by the time limit or by ``max_steps``."""
    policy_step: int
    """Training step of the policy that acted (0 for a random policy)."""
    random_policy: bool
    """A random policy acted (asked for, or the job had no policy yet)."""
    dt: float
    """Simulated seconds per step."""
    gif: bytes = b""
    """The animated GIF, when asked for (``IPython.display.Image(data=episode.gif)``)."""


@dataclass(frozen=True)
class ExportedPolicy:
    """Where `Client.export_policy` wrote a policy, and its description."""

    safetensors_path: str
    description_path: str
    description: dict[str, Any]
    """The JSON description: algo, env_id, head, module, layers, action_space, output, ..."""
    policy_step: int
