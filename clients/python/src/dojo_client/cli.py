"""`dojo-client`: the command-line tool over `Client`.

Exit codes: 0 success, 1 the watched job ended FAILED, 2 usage or connection error (any
error the server returns, too: the message names its status code).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from datetime import datetime
from typing import Any, Sequence, TextIO

from .client import Client, default_address
from .errors import DojoError
from .plot import plot_learning_curve
from .types import (
    Checkpoint,
    CheckpointEvent,
    EpisodeEvent,
    EvaluationEvent,
    Job,
    JobState,
    StateChangeEvent,
)

EXIT_OK = 0
EXIT_JOB_FAILED = 1
EXIT_USAGE = 2


def parse_assignment(text: str) -> tuple[str, Any]:
    """``key=value`` with the value read as JSON when it parses (64, [64, 64], true), else
    as a string ("auto", "lin_7.3e-4")."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        value: Any = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value


def parse_label(text: str) -> tuple[str, str]:
    """``key=value`` with the value kept as a string."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    p = argparse.ArgumentParser(
        prog="dojo-client", description="Drive a dojo training server: start, watch, stop jobs."
    )
    p.add_argument(
        "--address",
        default=default_address(),
        help="server HOST:PORT (default: $DOJO_ADDRESS or 127.0.0.1:50051)",
    )
    p.add_argument("--token", default=None, help="bearer token, for servers run with --token")
    p.add_argument("--tls", action="store_true", help="connect over TLS")
    p.add_argument("--ca-cert", default=None, help="PEM file of the CA to trust with --tls")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("start", help="start a job; prints its id as the last line")
    s.add_argument("algo", help="algorithm: sac, td3, ddpg")
    s.add_argument("env", help="environment id, e.g. Pendulum-v1")
    s.add_argument("--steps", type=int, default=100_000, help="budget in env steps")
    s.add_argument("--seed", type=int, default=None, help="seed (default 0)")
    s.add_argument(
        "--set",
        dest="hyperparams",
        action="append",
        type=parse_assignment,
        default=[],
        metavar="KEY=VALUE",
        help="hyperparameter override, value as JSON: --set net_arch=[64,64] --set ent_coef=auto",
    )
    s.add_argument(
        "--env-param",
        dest="env_params",
        action="append",
        type=parse_assignment,
        default=[],
        metavar="KEY=VALUE",
        help="environment parameter, e.g. --env-param g=9.81",
    )
    s.add_argument("--stop-score", type=float, default=None, help="succeed at this 100-ep mean")
    s.add_argument("--name", default=None, help="display name")
    s.add_argument(
        "--label", dest="labels", action="append", type=parse_label, default=[], metavar="K=V"
    )
    s.add_argument("--eval-every", type=int, default=0, help="evaluate every N steps (0: never)")
    s.add_argument("--eval-episodes", type=int, default=0, help="episodes per evaluation (0: 5)")
    s.add_argument(
        "--checkpoint-every", type=int, default=0, help="checkpoint every N steps (0: 10000)"
    )
    s.add_argument(
        "--patience",
        type=int,
        default=0,
        help="early stopping: end after N evaluations without improvement (needs --eval-every)",
    )
    s.add_argument(
        "--min-delta",
        type=float,
        default=0.0,
        help="with --patience: the improvement of the evaluation mean that counts (default 0)",
    )
    s.add_argument(
        "--patience-warmup",
        type=int,
        default=0,
        metavar="N",
        help="with --patience: the first N evaluations never count against it",
    )
    s.add_argument(
        "--keep-checkpoints",
        type=int,
        default=0,
        metavar="N",
        help="keep the latest N checkpoints plus the best (default: only the latest)",
    )

    ls = sub.add_parser("list", help="list jobs, newest first")
    ls.add_argument("--state", default=None, choices=[s.value for s in JobState], type=str.upper)
    ls.add_argument(
        "--label", dest="labels", action="append", type=parse_label, default=[], metavar="K=V"
    )
    ls.add_argument("--limit", type=int, default=None)

    g = sub.add_parser("get", help="print one job as JSON")
    g.add_argument("job_id")

    w = sub.add_parser("watch", help="live table of a job's episodes until it ends")
    w.add_argument("job_id")
    w.add_argument("--from-episode", type=int, default=0, help="first episode to show")
    w.add_argument("--plot", default=None, metavar="FILE.png", help="write the learning curve")
    w.add_argument("--every", type=int, default=1, help="print every Nth episode")

    st = sub.add_parser("stop", help="stop a job (it checkpoints first)")
    st.add_argument("job_id")

    pa = sub.add_parser("pause", help="pause a job (it checkpoints and frees its slot)")
    pa.add_argument("job_id")
    re_ = sub.add_parser("resume", help="resume a paused job where it paused")
    re_.add_argument("job_id")

    ck = sub.add_parser("checkpoints", help="list the checkpoints a job keeps")
    ck.add_argument("job_id")

    e = sub.add_parser("export", help="write a job's policy as safetensors + JSON")
    e.add_argument("job_id")
    e.add_argument("path", help="weights file, e.g. policy.safetensors (JSON goes beside it)")
    e.add_argument("--best", action="store_true", help="the best policy instead of the latest")

    sub.add_parser("envs", help="list the environments")
    sub.add_parser("algos", help="list the algorithms and their defaults")
    return p


def _jsonable(value: Any) -> Any:
    """Dataclasses, datetimes and enums turned into JSON values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, datetime):
        return value.isoformat()
    if isinstance(value, JobState):
        return value.value
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _fmt(x: float | None, width: int = 10) -> str:
    return f"{'-':>{width}}" if x is None else f"{x:>{width}.2f}"


def print_jobs(jobs: Sequence[Job], out: TextIO) -> None:
    """A table of jobs: id, state, algo, env, progress, episodes, mean_100, name."""
    print(
        f"{'JOB':<10} {'STATE':<10} {'ALGO':<5} {'ENV':<26} {'STEPS':>21} "
        f"{'EPISODES':>8} {'MEAN_100':>10}  NAME",
        file=out,
    )
    for j in jobs:
        steps = f"{j.steps_done}/{j.spec.total_steps}"
        print(
            f"{j.job_id:<10} {j.state.value:<10} {j.spec.algo:<5} {j.spec.env:<26} {steps:>21} "
            f"{j.episodes_done:>8} {_fmt(j.mean_100)}  {j.spec.name}",
            file=out,
        )


def print_checkpoints(checkpoints: Sequence[Checkpoint], out: TextIO) -> None:
    """A table of kept checkpoints, oldest first: step, time, size, evaluation mean, flags."""
    print(f"{'STEP':>12} {'WRITTEN':<25} {'BYTES':>12} {'EVAL_MEAN':>10}  KEPT AS", file=out)
    for c in checkpoints:
        written = c.time.isoformat(timespec="seconds") if c.time else "-"
        flags = ", ".join(f for f, on in (("latest", c.latest), ("best", c.best)) if on)
        print(
            f"{c.total_steps:>12} {written:<25} {c.bytes:>12} {_fmt(c.eval_mean_return)}  "
            f"{flags or '-'}",
            file=out,
        )


EPISODE_HEADER = (
    f"{'EPISODE':>8} {'STEPS':>9} {'RETURN':>10} {'MEAN_100':>10} {'BEST':>10} {'LEN':>5} "
    f"{'STEPS/S':>9}"
)


def episode_line(e: EpisodeEvent) -> str:
    """One row of the watch table."""
    return (
        f"{e.episode:>8} {e.total_steps:>9} {_fmt(e.episode_return)} {_fmt(e.mean_100)} "
        f"{_fmt(e.best_return)} {e.length:>5} {e.steps_per_sec:>9.0f}"
    )


def watch(client: Client, args: argparse.Namespace, out: TextIO) -> int:
    """Prints the live table until the job ends; writes the plot; exit 1 if FAILED."""
    episodes: list[EpisodeEvent] = []
    print(EPISODE_HEADER, file=out, flush=True)
    final: JobState | None = None
    for event in client.watch(args.job_id, from_episode=args.from_episode):
        if isinstance(event, EpisodeEvent):
            episodes.append(event)
            if args.every <= 1 or event.episode % args.every == 0:
                print(episode_line(event), file=out, flush=True)
        elif isinstance(event, EvaluationEvent):
            print(
                f"# eval at {event.total_steps} steps: {event.mean_return:.2f} "
                f"+- {event.std_return:.2f} over {event.episodes} episodes",
                file=out,
                flush=True,
            )
        elif isinstance(event, CheckpointEvent):
            pass  # routine; `get` shows the latest checkpoint step
        elif isinstance(event, StateChangeEvent):
            print(f"# {event.state.value}: {event.reason}", file=out, flush=True)
            if event.state.ended:
                final = event.state
    if args.plot:
        plot_learning_curve(episodes, args.plot, title=f"{args.job_id}")
        print(f"# plot written to {args.plot}", file=out)
    return EXIT_JOB_FAILED if final is JobState.FAILED else EXIT_OK


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Runs one parsed command against the server; returns the exit code."""
    root = None
    if args.ca_cert:
        with open(args.ca_cert, "rb") as f:
            root = f.read()
    with Client(args.address, token=args.token, tls=args.tls, root_certificates=root) as client:
        if args.command == "start":
            job = client.start_job(
                args.algo,
                args.env,
                args.steps,
                seed=args.seed,
                hyperparams=dict(args.hyperparams),
                env_params=dict(args.env_params),
                stop_score=args.stop_score,
                name=args.name,
                labels=dict(args.labels),
                eval_every_steps=args.eval_every,
                eval_episodes=args.eval_episodes,
                checkpoint_every_steps=args.checkpoint_every,
                patience=args.patience,
                min_delta=args.min_delta,
                patience_warmup_evals=args.patience_warmup,
                keep_checkpoints=args.keep_checkpoints,
            )
            print(
                f"started {job.job_id} ({job.state.value}): {job.spec.algo} on {job.spec.env}",
                file=out,
            )
            print(job.job_id, file=out)
        elif args.command == "list":
            print_jobs(client.list_jobs(args.state, dict(args.labels), args.limit), out)
        elif args.command == "get":
            print(json.dumps(_jsonable(client.get_job(args.job_id)), indent=2), file=out)
        elif args.command == "watch":
            return watch(client, args, out)
        elif args.command in ("stop", "pause", "resume"):
            act = {"stop": client.stop_job, "pause": client.pause_job, "resume": client.resume_job}
            job = act[args.command](args.job_id)
            print(f"{job.job_id} {job.state.value}: {job.reason}", file=out)
        elif args.command == "checkpoints":
            print_checkpoints(client.list_checkpoints(args.job_id), out)
        elif args.command == "export":
            exported = client.export_policy(
                args.job_id, args.path, policy="best" if args.best else "current"
            )
            print(exported.safetensors_path, file=out)
            print(exported.description_path, file=out)
        elif args.command == "envs":
            for env in client.environments():
                print(
                    f"{env.id:<28} obs {env.observation_space.shape} act {env.action_space.shape}"
                    f"  {env.summary}",
                    file=out,
                )
        elif args.command == "algos":
            for algo in client.algorithms():
                print(f"{algo.name}: {algo.summary}", file=out)
                print(f"  defaults: {json.dumps(algo.defaults, sort_keys=True)}", file=out)
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `dojo-client`; returns (and, as a script, exits with) the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse exits 2 on usage errors, 0 for --help
        return int(e.code or 0)
    try:
        return run(args, sys.stdout)
    except DojoError as e:
        print(f"dojo-client: {e.code_name}: {e.message}", file=sys.stderr)
        return EXIT_USAGE
    except (OSError, ValueError) as e:
        print(f"dojo-client: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
