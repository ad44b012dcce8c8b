"""Jobs' metric streams as TensorBoard event files (`dojo-client tensorboard`).

Each job gets a run directory ``<logdir>/<job_id>-<name>`` (the name made path-safe; the
algorithm and environment when the job has no name) holding:

- scalars at the environment step they happened at: ``charts/episodic_return``,
  ``charts/episodic_length``, ``charts/mean_100_return`` and ``charts/SPS`` per training
  episode (CleanRL's names), every loss and statistic the learner reports under its own key
  (``losses/qf1_loss``, ``losses/alpha`` for SAC's entropy coefficient, ``losses/approx_kl``,
  ...), and ``eval/mean_return``, ``eval/std_return`` (and ``eval/success_rate`` on goal
  environments) per evaluation;
- text: ``hyperparameters`` (every resolved hyperparameter), ``spec`` (the job as submitted)
  and ``events`` (state changes and hyperparameter updates, at their step).

Writing is resumable: the run directory keeps the sequence number of the last event written
(``dojo_sequence.json``), so running the command again (or `--follow` after a restart) appends
what is new instead of writing the history twice. Needs ``tensorboardX`` (the ``tensorboard``
extra).
"""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, TextIO

from .client import Client
from .errors import DojoError
from .types import (
    CheckpointEvent,
    EpisodeEvent,
    EvaluationEvent,
    Event,
    Job,
    StateChangeEvent,
    UpdateEvent,
)

#: The file in a run directory that records the last event written.
PROGRESS_FILE = "dojo_sequence.json"
#: How often `follow` looks for new jobs, in seconds.
DISCOVERY_INTERVAL = 5.0


def _summary_writer() -> Any:
    """tensorboardX's SummaryWriter, or an ImportError saying what to install."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError as e:
        raise ImportError(
            f"dojo-client tensorboard needs tensorboardX ({e}); install it with: "
            "pip install 'dojo-client[tensorboard]'"
        ) from e
    return SummaryWriter


def run_name(job: Job) -> str:
    """``<job_id>-<name>``, path-safe; the algorithm and environment stand in for no name."""
    name = job.spec.name or f"{job.spec.algo}-{job.spec.env}"
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._")[:100]
    return f"{job.job_id}-{safe}" if safe else job.job_id


def _markdown_table(values: dict[str, Any]) -> str:
    rows = [f"| {k} | `{json.dumps(v)}` |" for k, v in sorted(values.items())]
    return "\n".join(["| name | value |", "| --- | --- |", *rows])


def write_job(client: Client, job: Job, logdir: str | Path) -> Path:
    """Writes job `job`'s events to its run directory under `logdir`, following the stream
    until the job ends (at once for an ended job), and returns the run directory."""
    run_dir = Path(logdir) / run_name(job)
    run_dir.mkdir(parents=True, exist_ok=True)
    progress = run_dir / PROGRESS_FILE
    last = json.loads(progress.read_text())["sequence"] if progress.exists() else 0
    writer: Any = None  # made with the first new event: a run with nothing new adds no file

    def opened() -> Any:
        nonlocal writer
        if writer is None:
            writer = _summary_writer()(logdir=str(run_dir))
            if last == 0:
                writer.add_text("hyperparameters", _markdown_table(job.hyperparams), 0)
                spec = {k: v for k, v in vars(job.spec).items() if v not in (None, {}, "", 0)}
                text = json.dumps(spec, indent=2, default=str)
                writer.add_text("spec", f"```\n{text}\n```", 0)
        return writer

    try:
        step = 0
        for event in client.watch(job.job_id):
            if event.sequence <= last:
                if isinstance(event, (EpisodeEvent, EvaluationEvent, CheckpointEvent)):
                    step = event.total_steps
                continue
            step = _write_event(opened(), event, step)
            last = event.sequence
            if not isinstance(event, EpisodeEvent):
                # Episodes are many; the others are the places a resumed writer restarts from.
                _save_progress(progress, last)
        _save_progress(progress, last)
    finally:
        if writer is not None:
            writer.close()
    return run_dir


def _write_event(writer: Any, event: Event, step: int) -> int:
    """Writes one event at its environment step (the last known one for events without a
    step of their own) and returns that step."""
    if isinstance(event, EpisodeEvent):
        step = event.total_steps
        writer.add_scalar("charts/episodic_return", event.episode_return, step)
        writer.add_scalar("charts/episodic_length", event.length, step)
        writer.add_scalar("charts/mean_100_return", event.mean_100, step)
        writer.add_scalar("charts/SPS", event.steps_per_sec, step)
        if event.success is not None:
            writer.add_scalar("charts/success", float(event.success), step)
        for key, value in event.losses.items():
            writer.add_scalar(key, value, step)
    elif isinstance(event, EvaluationEvent):
        step = event.total_steps
        writer.add_scalar("eval/mean_return", event.mean_return, step)
        writer.add_scalar("eval/std_return", event.std_return, step)
        if event.success_rate is not None:
            writer.add_scalar("eval/success_rate", event.success_rate, step)
    elif isinstance(event, CheckpointEvent):
        step = event.total_steps
    elif isinstance(event, StateChangeEvent):
        writer.add_text("events", f"{event.state.value}: {event.reason}", step)
    elif isinstance(event, UpdateEvent):
        step = event.total_steps
        writer.add_text("events", event.summary, step)
    return step


def _save_progress(path: Path, sequence: int) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"sequence": sequence}))
    tmp.replace(path)


def export(
    client: Client,
    logdir: str | Path,
    job_ids: Iterable[str] = (),
    *,
    follow: bool = False,
    out: TextIO | None = None,
    stop: Callable[[], bool] = lambda: False,
) -> list[Path]:
    """Writes the given jobs (every job of the server when none are given) under `logdir`.

    Without `follow`, jobs still running are followed to their end, one after another. With
    `follow`, each job is followed on its own thread, and without `job_ids` the server is
    asked for new jobs every few seconds, until `stop()` returns True (Ctrl-C in the
    command). Returns the run directories written; prints each to `out` as it starts.
    """
    _summary_writer()  # fail before any work when tensorboardX is missing
    given = list(job_ids)
    done: list[Path] = []
    started: set[str] = set()
    threads: list[threading.Thread] = []
    errors: list[BaseException] = []

    def one(job: Job) -> None:
        try:
            done.append(write_job(client, job, logdir))
        except (DojoError, OSError) as e:  # reported at the end, the other jobs go on
            errors.append(e)

    def jobs_now() -> list[Job]:
        if given:
            return [client.get_job(j) for j in given if j not in started]
        return [j for j in reversed(client.list_jobs()) if j.job_id not in started]

    while True:
        for job in jobs_now():
            started.add(job.job_id)
            if out is not None:
                print(Path(logdir) / run_name(job), file=out, flush=True)
            if follow:
                t = threading.Thread(target=one, args=(job,), daemon=True)
                t.start()
                threads.append(t)
            else:
                one(job)
        if (
            not follow
            or given
            and len(started) == len(given)
            and not any(t.is_alive() for t in threads)
        ):
            break
        deadline = time.monotonic() + DISCOVERY_INTERVAL
        while time.monotonic() < deadline and not stop():
            time.sleep(0.1)
        if stop():
            break
    if not follow:
        for t in threads:
            t.join()
    if errors:
        raise errors[0]
    return done


__all__ = ["export", "run_name", "write_job", "PROGRESS_FILE"]
