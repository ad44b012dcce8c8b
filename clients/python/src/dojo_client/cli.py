"""`dojo-client`: the command-line tool over `Client` (and `Sweep` for `dojo-client sweep`).

Exit codes: 0 success, 1 the watched job ended FAILED, 2 usage or connection error (any
error the server returns, too: the message names its status code), 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence, TextIO

from .client import Client, default_address
from .errors import DojoError
from .plot import plot_learning_curve, require_matplotlib
from .sweep import (
    Sweep,
    SweepError,
    SweepInterrupted,
    format_table,
    format_value,
    is_range,
    load_sweep_file,
    parse_seeds,
)
from .types import (
    Checkpoint,
    CheckpointEvent,
    EpisodeEvent,
    EvaluationEvent,
    InitFrom,
    Job,
    JobState,
    StateChangeEvent,
    UpdateEvent,
)

EXIT_OK = 0
EXIT_JOB_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _json_or_text(raw: str) -> Any:
    """`raw` read as JSON when it parses (64, [64, 64], true), else the string itself."""
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def parse_assignment(text: str) -> tuple[str, Any]:
    """``key=value`` with the value read as JSON when it parses (64, [64, 64], true), else
    as a string ("auto", "lin_7.3e-4")."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), _json_or_text(raw)


def parse_choices(text: str) -> tuple[str, list[Any]]:
    """``key=v1,v2,...``: the values comma-separated, each read as `parse_assignment` reads
    one (``learning_rate=1e-3,3e-4``, ``net_arch=[64,64],[256,256]``, ``ent_coef=auto,0.1``).
    One value (``net_arch=[64,64]``) is a list of one."""
    key, sep, raw = text.partition("=")
    if not sep or not key or not raw:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE[,VALUE...], got {text!r}")
    try:
        values = json.loads(f"[{raw}]")  # numbers, lists and quoted strings, commas and all
    except json.JSONDecodeError:
        values = [_json_or_text(part) for part in raw.split(",")]
    return key.strip(), values


def parse_init_from(text: str) -> InitFrom:
    """``JOB``, ``JOB@latest``, ``JOB@best`` or ``JOB@STEP``, as `--init-from` takes it."""
    try:
        return InitFrom.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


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
        action="append",
        default=None,
        help="server HOST:PORT (default: $DOJO_ADDRESS or 127.0.0.1:50051); "
        "repeat it for a sweep over several servers",
    )
    p.add_argument("--token", default=None, help="bearer token, for servers run with --token")
    p.add_argument("--tls", action="store_true", help="connect over TLS")
    p.add_argument("--ca-cert", default=None, help="PEM file of the CA to trust with --tls")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("start", help="start a job; prints its id as the last line")
    s.add_argument("algo", help="algorithm: sac, td3, ddpg")
    s.add_argument("env", help="environment id, e.g. Pendulum-v1")
    s.add_argument("--seed", type=int, default=None, help="seed (default 0)")
    _add_job_options(s, sweep=False)

    sw = sub.add_parser(
        "sweep",
        help="grid or random search over hyperparameters and seeds, over one or more servers",
        description="Runs every configuration with every seed as a job, spread over the "
        "servers, then prints the final evaluations per configuration (mean +- std over "
        "seeds). Ctrl-C stops the sweep's jobs and prints the partial table.",
    )
    sw.add_argument("algo", nargs="?", default=None, help="algorithm (or `algo` in --file)")
    sw.add_argument("env", nargs="?", default=None, help="environment id (or `env` in --file)")
    sw.add_argument(
        "-f", "--file", default=None, metavar="SWEEP.json",
        help="the sweep as JSON (or YAML with PyYAML); options given here override it",
    )  # fmt: skip
    sw.add_argument(
        "--address", dest="sweep_addresses", action="append", default=[], metavar="HOST:PORT",
        help="a server to run on; repeat for several (with the global --address too)",
    )  # fmt: skip
    sw.add_argument("--seeds", default=None, help="seeds: 0-4, 0,2,5 or 0-2,7 (default 0)")
    _add_job_options(sw, sweep=True)
    sw.add_argument(
        "--random", type=int, default=None, metavar="N",
        help="draw N configurations at random instead of running the whole grid",
    )  # fmt: skip
    sw.add_argument(
        "--sweep-seed", type=int, default=None, help="seed of the random draws (default 0)"
    )
    sw.add_argument(
        "--jobs-per-server", type=int, default=None, metavar="N",
        help="at most N unfinished jobs of the sweep on each server, the next run going to "
        "the least loaded (default: submit every run at once; servers queue the excess)",
    )  # fmt: skip
    sw.add_argument(
        "--plot", default=None, metavar="FILE.png",
        help="write the mean evaluation curves with a min-max band over seeds",
    )  # fmt: skip
    sw.add_argument("--dry-run", action="store_true", help="print the planned runs and exit")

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

    u = sub.add_parser(
        "update", help="change a job's budget, stop score, evaluations or hyperparameters"
    )
    u.add_argument("job_id")
    u.add_argument("--steps", type=int, default=None, help="new budget in env steps")
    score = u.add_mutually_exclusive_group()
    score.add_argument("--stop-score", type=float, default=None, help="new stop score")
    score.add_argument("--clear-stop-score", action="store_true", help="remove the stop score")
    u.add_argument("--eval-every", type=int, default=None, help="evaluate every N steps (0: never)")
    u.add_argument("--eval-episodes", type=int, default=None, help="episodes per evaluation")
    u.add_argument(
        "--set",
        dest="hyperparams",
        action="append",
        type=parse_assignment,
        default=[],
        metavar="KEY=VALUE",
        help="new hyperparameter value, as JSON or text, of those the algorithm can change "
        "mid-run: --set learning_rate=3e-4 --set clip_range=lin_0.1",
    )
    ck = sub.add_parser("checkpoints", help="list the checkpoints a job keeps")
    ck.add_argument("job_id")

    e = sub.add_parser("export", help="write a job's policy as safetensors + JSON, or ONNX")
    e.add_argument("job_id")
    e.add_argument(
        "path",
        nargs="?",
        help="weights file, e.g. policy.safetensors (JSON goes beside it)",
    )
    e.add_argument(
        "--onnx",
        metavar="FILE",
        help="also (or only, without PATH) write the deterministic policy as an ONNX model",
    )
    e.add_argument("--best", action="store_true", help="the best policy instead of the latest")

    tb = sub.add_parser(
        "tensorboard",
        help="write jobs' metrics as TensorBoard event files (needs tensorboardX)",
        description="Writes each job's episodes, losses and evaluations as TensorBoard "
        "scalars under LOGDIR/<job_id>-<name>, with its hyperparameters as text; running "
        "jobs are followed to their end. Run again to append what is new.",
    )
    tb.add_argument("job_ids", nargs="*", metavar="JOB", help="jobs (default: every job)")
    tb.add_argument("--logdir", required=True, help="TensorBoard's --logdir")
    tb.add_argument(
        "--follow",
        action="store_true",
        help="keep writing as jobs run and pick up new ones (without JOBs), until Ctrl-C",
    )

    rn = sub.add_parser("render", help="play one episode of a job's policy into an animated GIF")
    rn.add_argument("job_id")
    rn.add_argument("--out", required=True, metavar="FILE", help="the GIF to write")
    rn.add_argument("--best", action="store_true", help="the best policy instead of the latest")
    rn.add_argument("--random", action="store_true", help="act at random instead of the policy")
    rn.add_argument("--seed", type=int, default=0, help="seed of the episode (default 0)")
    rn.add_argument(
        "--max-steps", type=int, default=0, help="steps at most (default: the time limit)"
    )
    rn.add_argument("--width", type=int, default=0, help="GIF width in pixels (default 400)")

    sub.add_parser("envs", help="list the environments")
    sub.add_parser("algos", help="list the algorithms and their defaults")
    return p


def _add_job_options(p: argparse.ArgumentParser, *, sweep: bool) -> None:
    """The options of a job's spec that `start` and `sweep` share. For `sweep`, `--set` takes
    comma-separated values to search over, and unset options leave the --file's values."""
    p.add_argument(
        "--steps", type=int, default=None if sweep else 100_000,
        help="budget in env steps per run (required, here or in --file)"
        if sweep else "budget in env steps",
    )  # fmt: skip
    if sweep:
        p.add_argument(
            "--set", dest="hyperparams", action="append", type=parse_choices, default=[],
            metavar="KEY=VALUE[,VALUE...]",
            help="hyperparameter: one value is fixed, several are searched "
            "(--set learning_rate=1e-3,3e-4 --set net_arch=[64,64])",
        )  # fmt: skip
    else:
        p.add_argument(
            "--set", dest="hyperparams", action="append", type=parse_assignment, default=[],
            metavar="KEY=VALUE",
            help="hyperparameter override, value as JSON: --set net_arch=[64,64] "
            "--set ent_coef=auto",
        )  # fmt: skip
    p.add_argument(
        "--env-param", dest="env_params", action="append", type=parse_assignment, default=[],
        metavar="KEY=VALUE", help="environment parameter, e.g. --env-param g=9.81",
    )  # fmt: skip
    p.add_argument("--stop-score", type=float, default=None, help="succeed at this 100-ep mean")
    p.add_argument(
        "--name",
        default=None,
        help="the sweep's name, its jobs' `sweep` label (default sweep-<UTC time>)"
        if sweep
        else "display name",
    )
    p.add_argument(
        "--label", dest="labels", action="append", type=parse_label, default=[], metavar="K=V"
    )
    p.add_argument(
        "--eval-every", type=int, default=None if sweep else 0,
        help="evaluate every N steps (default a tenth of --steps)"
        if sweep else "evaluate every N steps (0: never)",
    )  # fmt: skip
    p.add_argument(
        "--eval-episodes", type=int, default=None if sweep else 0,
        help="episodes per evaluation (default the server's 5)",
    )  # fmt: skip
    p.add_argument(
        "--patience", type=int, default=None if sweep else 0,
        help="early stopping: end after N evaluations without improvement"
        + ("" if sweep else " (needs --eval-every)"),
    )  # fmt: skip
    p.add_argument(
        "--min-delta", type=float, default=None if sweep else 0.0,
        help="with --patience: the improvement of the evaluation mean that counts (default 0)",
    )  # fmt: skip
    p.add_argument(
        "--keep-checkpoints", type=int, default=None if sweep else 0, metavar="N",
        help="keep the latest N checkpoints plus the best (default: only the latest)",
    )  # fmt: skip
    if sweep:
        return
    p.add_argument(
        "--checkpoint-every", type=int, default=0, help="checkpoint every N steps (0: 10000)"
    )
    p.add_argument(
        "--patience-warmup", type=int, default=0, metavar="N",
        help="with --patience: the first N evaluations never count against it",
    )  # fmt: skip
    p.add_argument(
        "--init-from", type=parse_init_from, default=None, metavar="JOB[@latest|@best|@STEP]",
        help="start from a kept checkpoint of another job of this server (default its latest); "
        "--steps counts from that job's start",
    )  # fmt: skip
    p.add_argument(
        "--init-replay-buffer", action="store_true",
        help="with --init-from: also take that job's replay buffer",
    )  # fmt: skip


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
    evaluations: list[EvaluationEvent] = []
    print(EPISODE_HEADER, file=out, flush=True)
    final: JobState | None = None
    for event in client.watch(args.job_id, from_episode=args.from_episode):
        if isinstance(event, EpisodeEvent):
            episodes.append(event)
            if args.every <= 1 or event.episode % args.every == 0:
                print(episode_line(event), file=out, flush=True)
        elif isinstance(event, EvaluationEvent):
            evaluations.append(event)
            print(
                f"# eval at {event.total_steps} steps: {event.mean_return:.2f} "
                f"+- {event.std_return:.2f} over {event.episodes} episodes",
                file=out,
                flush=True,
            )
        elif isinstance(event, CheckpointEvent):
            pass  # routine; `get` shows the latest checkpoint step
        elif isinstance(event, UpdateEvent):
            print(f"# {event.summary}", file=out, flush=True)
        elif isinstance(event, StateChangeEvent):
            print(f"# {event.state.value}: {event.reason}", file=out, flush=True)
            if event.state.ended:
                final = event.state
    if args.plot:
        spec = client.get_job(args.job_id).spec
        title = f"{args.job_id}: {spec.algo} on {spec.env}" + (
            f" ({spec.name})" if spec.name else ""
        )
        plot_learning_curve(episodes, args.plot, title=title, evaluations=evaluations)
        print(f"# plot written to {args.plot}", file=out)
    return EXIT_JOB_FAILED if final is JobState.FAILED else EXIT_OK


def sweep_from_args(args: argparse.Namespace) -> Sweep:
    """The sweep the command line describes: the --file's settings, overridden by the options
    (a `--set` key replaces the file's entry for it, fixed or searched)."""
    source = args.file or "sweep"
    data = load_sweep_file(args.file) if args.file else {}
    for key, given in (("algo", args.algo), ("env", args.env), ("steps", args.steps)):
        if given is None and data.get(key) is None:
            option = key.upper() if key != "steps" else "--steps N"
            raise SweepError(f"{source}: {option} is required (on the command line or in --file)")
    options = {
        "algo": args.algo, "env": args.env, "steps": args.steps, "name": args.name,
        "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
        "stop_score": args.stop_score, "random": args.random, "sweep_seed": args.sweep_seed,
        "patience": args.patience, "min_delta": args.min_delta,
        "keep_checkpoints": args.keep_checkpoints,
    }  # fmt: skip
    data.update({key: value for key, value in options.items() if value is not None})
    if args.seeds is not None:
        data["seeds"] = parse_seeds(args.seeds)
    tables = {}
    for key in ("hyperparams", "search", "env_params", "labels"):
        table = data.get(key) or {}
        if not isinstance(table, dict):
            raise SweepError(f"{source}: {key}: a mapping of name to value, got {table!r}")
        tables[key] = dict(table)
    for key, values in args.hyperparams:
        tables["hyperparams"].pop(key, None)
        tables["search"].pop(key, None)
        if len(values) > 1:
            tables["search"][key] = values
        elif is_range(values[0]):
            tables["search"][key] = values[0]
        else:
            tables["hyperparams"][key] = values[0]
    tables["env_params"].update(dict(args.env_params))
    tables["labels"].update(dict(args.labels))
    return Sweep.from_dict({**data, **tables}, source=source)


def print_plan(sweep: Sweep, addresses: Sequence[str], per_server: int | None, out: TextIO) -> None:
    """The planned runs, one a line: index, configuration, seed, server, searched values."""
    runs = sweep.runs()
    configs = sweep.configurations()
    print(
        f"# sweep {sweep.name}: {len(configs)} configurations x {len(sweep.seeds)} seeds = "
        f"{len(runs)} runs of {sweep.algo} on {sweep.env}, {sweep.steps} steps each, "
        f"evaluated every {sweep.eval_every_steps} steps",
        file=out,
    )
    if sweep.hyperparams:
        print(f"# fixed: {json.dumps(dict(sweep.hyperparams))}", file=out)
    if per_server is None:
        print(f"# all submitted at once, round-robin over {len(addresses)} servers", file=out)
    else:
        print(
            f"# at most {per_server} at a time on each of {len(addresses)} servers, "
            "each next run to the least loaded",
            file=out,
        )
    keys = list(sweep.search)
    header = ["RUN", "CONFIG", "SEED", *(["SERVER"] if per_server is None else []), *keys]
    rows = []
    for i, r in enumerate(runs):
        server = [addresses[i % len(addresses)]] if per_server is None else []
        values = [format_value(configs[r.config][k]) for k in keys]
        rows.append([str(i), str(r.config), str(r.seed), *server, *values])
    print(format_table(header, rows), file=out)


def sweep_command(args: argparse.Namespace, out: TextIO) -> int:
    """`dojo-client sweep`: plans, runs over the servers, prints the table, writes the plot."""
    sweep = sweep_from_args(args)
    addresses = list(dict.fromkeys([*(args.address or []), *args.sweep_addresses]))
    addresses = addresses or [default_address()]
    if args.dry_run:
        print_plan(sweep, addresses, args.jobs_per_server, out)
        return EXIT_OK
    if args.plot:
        require_matplotlib()  # now, rather than after the sweep
    root = _read_ca(args)
    clients = [Client(a, token=args.token, tls=args.tls, root_certificates=root) for a in addresses]
    try:
        print(
            f"# sweep {sweep.name}: {len(sweep.configurations())} configurations x "
            f"{len(sweep.seeds)} seeds on {len(clients)} servers "
            f"(dojo-client list --label sweep={sweep.name})",
            file=out,
            flush=True,
        )
        code = EXIT_OK
        try:
            result = sweep.run(
                clients,
                jobs_per_server=args.jobs_per_server,
                progress=lambda line: print(f"# {line}", file=out, flush=True),
            )
        except SweepInterrupted as e:
            result, code = e.result, EXIT_INTERRUPTED
            print("# interrupted: the unfinished jobs were stopped; partial results", file=out)
        print(
            "# final evaluation per configuration, best first: mean +- std over seeds of "
            "each run's last evaluation",
            file=out,
        )
        print(result.table(), file=out, flush=True)
        if args.plot:
            result.plot(args.plot)
            print(f"# plot written to {args.plot}", file=out)
        return code
    finally:
        for c in clients:
            c.close()


def init_from_args(args: argparse.Namespace) -> InitFrom | None:
    """The `start` command's --init-from with --init-replay-buffer, or None."""
    if args.init_from is None:
        if args.init_replay_buffer:
            raise ValueError("--init-replay-buffer needs --init-from")
        return None
    return dataclasses.replace(args.init_from, replay_buffer=args.init_replay_buffer)


def _read_ca(args: argparse.Namespace) -> bytes | None:
    """The --ca-cert file's bytes, if given."""
    if not args.ca_cert:
        return None
    with open(args.ca_cert, "rb") as f:
        return f.read()


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Runs one parsed command against the server; returns the exit code."""
    if args.command == "sweep":
        return sweep_command(args, out)
    if args.address and len(args.address) > 1:
        raise ValueError(f"{args.command} talks to one server; only sweep takes several --address")
    address = args.address[0] if args.address else default_address()
    root = _read_ca(args)
    with Client(address, token=args.token, tls=args.tls, root_certificates=root) as client:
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
                init_from=init_from_args(args),
            )
            source = job.spec.init_from
            origin = f" from {source.job_id} at step {job.init_from_step}" if source else ""
            print(
                f"started {job.job_id} ({job.state.value}): {job.spec.algo} on {job.spec.env}"
                f"{origin}",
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
        elif args.command == "update":
            hyperparams = dict(args.hyperparams)
            job = client.update_job(
                args.job_id,
                total_steps=args.steps,
                stop_score=args.stop_score,
                hyperparams=hyperparams,
                clear_stop_score=args.clear_stop_score,
                eval_every_steps=args.eval_every,
                eval_episodes=args.eval_episodes,
            )
            # What is now set: the budget and each hyperparameter asked for, as resolved.
            shown = [f"total_steps {job.spec.total_steps}"]
            shown += [f"{k} {json.dumps(job.hyperparams.get(k))}" for k in sorted(hyperparams)]
            print(f"{job.job_id} {job.state.value}: {', '.join(shown)}", file=out)
        elif args.command == "tensorboard":
            from . import tensorboard

            tensorboard.export(client, args.logdir, args.job_ids, follow=args.follow, out=out)
        elif args.command == "checkpoints":
            print_checkpoints(client.list_checkpoints(args.job_id), out)
        elif args.command == "export":
            if args.path is None and args.onnx is None:
                raise ValueError("export: give PATH (safetensors), --onnx FILE, or both")
            policy = "best" if args.best else "current"
            if args.path is not None:
                exported = client.export_policy(args.job_id, args.path, policy=policy)
                print(exported.safetensors_path, file=out)
                print(exported.description_path, file=out)
            if args.onnx is not None:
                print(client.export_onnx(args.job_id, args.onnx, policy=policy).path, file=out)
        elif args.command == "render":
            episode = client.render(
                args.job_id,
                policy="best" if args.best else "current",
                seed=args.seed,
                gif=True,
                max_steps=args.max_steps,
                random_policy=args.random,
                width=args.width,
            )
            path = Path(args.out)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(episode.gif)
            actor = (
                "random policy"
                if episode.random_policy
                else f"policy of step {episode.policy_step}"
            )
            print(
                f"{path}: {episode.steps} steps of {episode.env_id} ({actor}), "
                f"return {episode.episode_return:.2f}",
                file=out,
            )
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
    except (OSError, ValueError, ImportError) as e:
        print(f"dojo-client: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
