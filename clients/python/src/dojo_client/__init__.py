"""dojo_client: drive a dojo training server from Python.

    from dojo_client import Client

    with Client("127.0.0.1:50051") as dojo:
        job = dojo.start_job("sac", "Pendulum-v1", steps=20_000)
        for event in dojo.watch(job.job_id):
            print(event)
        df = dojo.metrics(job.job_id)          # pandas DataFrame, one row per episode
        dojo.export_policy(job.job_id, "pendulum.safetensors")

    from dojo_client import Sweep              # seeds and a grid, over several servers

    sweep = Sweep("sac", "Pendulum-v1", 20_000, search={"learning_rate": [1e-3, 3e-4]},
                  seeds=[0, 1, 2])
    with Client("10.0.0.5:50051") as a, Client("10.0.0.6:50051") as b:
        print(sweep.run([a, b]).table())       # final evaluations, mean +- std over seeds

Results are dataclasses (`Job`, `EpisodeEvent`, ...); failures raise `DojoError` carrying
the gRPC status code and the server's message. The gRPC stubs in `dojo_client._proto` were
generated from the dojo repository's proto/ when this package was built.
"""

from .client import DEFAULT_ADDRESS, Client, default_address
from .errors import (
    AlreadyExists,
    DojoError,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    ResourceExhausted,
    Unauthenticated,
    Unavailable,
)
from .frames import EPISODE_COLUMNS, episode_rows, episodes_frame
from .plot import BandCurve, plot_band_curves, plot_learning_curve
from .sweep import (
    ConfigResult,
    Run,
    RunResult,
    Sweep,
    SweepError,
    SweepInterrupted,
    SweepResult,
    parse_seeds,
)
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
    ExportedOnnx,
    ExportedPolicy,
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

__version__ = "0.1.0"

__all__ = [
    "Algorithm",
    "AlreadyExists",
    "BandCurve",
    "Checkpoint",
    "CheckpointEvent",
    "Client",
    "ConfigResult",
    "DEFAULT_ADDRESS",
    "DojoError",
    "EPISODE_COLUMNS",
    "EarlyStopProgress",
    "Environment",
    "Episode",
    "EpisodeEvent",
    "EvaluationEvent",
    "Event",
    "ExportedOnnx",
    "ExportedPolicy",
    "FailedPrecondition",
    "Frame",
    "InitFrom",
    "InvalidArgument",
    "Job",
    "JobSpec",
    "JobState",
    "NotFound",
    "Parameter",
    "ResourceExhausted",
    "Run",
    "RunResult",
    "SettingChange",
    "Shape",
    "Space",
    "StateChangeEvent",
    "Sweep",
    "SweepError",
    "SweepInterrupted",
    "SweepResult",
    "Unauthenticated",
    "Unavailable",
    "UpdateEvent",
    "default_address",
    "episode_rows",
    "episodes_frame",
    "parse_seeds",
    "plot_band_curves",
    "plot_learning_curve",
]
