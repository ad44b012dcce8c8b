"""Sweeps: a grid or random search over hyperparameters and seeds, run as dojo jobs.

    from dojo_client import Client, Sweep

    sweep = Sweep(
        "sac", "Pendulum-v1", steps=20_000, seeds=[0, 1, 2],
        hyperparams={"net_arch": [64, 64]},                        # fixed in every run
        search={"learning_rate": [1e-3, 3e-4], "batch_size": [64, 256]},   # the grid
    )
    with Client("10.0.0.5:50051") as a, Client("10.0.0.6:50051") as b:
        result = sweep.run([a, b])
    print(result.table())              # final evaluation per configuration, best first
    result.plot("sweep.png")           # mean evaluation curves, min-max band over seeds

A sweep is planned offline: `configurations()` is the product of the `search` lists (a grid)
or, with `random=N`, N independent draws from them and from ranges such as
``{"log_uniform": [1e-4, 1e-3]}``, seeded by `sweep_seed`; `runs()` pairs every
configuration with every seed, seed by seed, so the first runs to finish cover every
configuration. `run()` submits each run as a job labelled ``sweep=<name>``,
``config=<index>``, ``seed=<seed>`` to the server with the fewest of the sweep's unfinished
jobs, waits for them, and returns a `SweepResult`. A run's score is its last deterministic
evaluation, so every run evaluates (by default every tenth of its budget).
"""

from __future__ import annotations

import itertools
import json
import math
import random as random_module
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .client import Client
from .errors import DojoError, FailedPrecondition, Unavailable
from .plot import BandCurve, plot_band_curves
from .types import EvaluationEvent, Job, JobSpec, JobState

#: The range kinds a search entry can name, e.g. ``{"log_uniform": [1e-4, 1e-3]}``.
RANGE_KINDS = ("uniform", "log_uniform", "int_uniform")
#: The labels every job of a sweep carries; a sweep's own `labels` may not use these keys.
SWEEP_LABELS = ("sweep", "config", "seed")
#: The keys a sweep file may have (the `Sweep` fields).
FILE_KEYS = (
    "name", "algo", "env", "steps", "seeds", "hyperparams", "env_params", "search", "random",
    "sweep_seed", "eval_every", "eval_episodes", "stop_score", "patience", "min_delta",
    "keep_checkpoints", "labels",
)  # fmt: skip


class SweepError(ValueError):
    """A sweep that cannot be planned or run; the message names the bad field."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during `Sweep.run`: the sweep's jobs were stopped; `result` holds what finished."""

    def __init__(self, result: SweepResult) -> None:
        super().__init__("sweep interrupted; its jobs were stopped")
        self.result = result


# -- planning ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Range:
    """A range to draw from in a random search: `kind` is one of `RANGE_KINDS`, bounds inclusive."""

    kind: str
    low: float
    high: float

    def draw(self, rng: random_module.Random) -> float | int:
        """One value drawn from the range with `rng`."""
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high)
        if self.kind == "log_uniform":
            return math.exp(rng.uniform(math.log(self.low), math.log(self.high)))
        return rng.randint(int(self.low), int(self.high))


def _range(key: str, entry: Mapping[str, Any]) -> Range:
    """The Range a search entry such as ``{"log_uniform": [1e-4, 1e-3]}`` describes."""
    where = f"search.{key}"
    if len(entry) != 1 or next(iter(entry)) not in RANGE_KINDS:
        raise SweepError(
            f"{where}: a range is one of {', '.join(RANGE_KINDS)} with [low, high], "
            f'e.g. {{"log_uniform": [1e-4, 1e-3]}}; got {json.dumps(entry)}'
        )
    kind, bounds = next(iter(entry.items()))
    if (
        not isinstance(bounds, (list, tuple))
        or len(bounds) != 2
        or not all(isinstance(b, (int, float)) and not isinstance(b, bool) for b in bounds)
    ):
        raise SweepError(f"{where}: {kind} needs two numbers [low, high], got {bounds!r}")
    low, high = bounds
    if not low < high:
        raise SweepError(f"{where}: {kind} needs low < high, got [{low}, {high}]")
    if kind == "log_uniform" and low <= 0:
        raise SweepError(f"{where}: log_uniform needs 0 < low, got [{low}, {high}]")
    if kind == "int_uniform" and not (float(low).is_integer() and float(high).is_integer()):
        raise SweepError(f"{where}: int_uniform needs whole bounds, got [{low}, {high}]")
    return Range(kind, low, high)


def is_range(value: Any) -> bool:
    """Whether `value` is written as a range: a one-key dict naming one of `RANGE_KINDS`."""
    return isinstance(value, Mapping) and len(value) == 1 and next(iter(value)) in RANGE_KINDS


def parse_seeds(text: str) -> list[int]:
    """Seeds written as ``0-4``, ``0,2,5`` or both (``0-2,7``), in that order, each once."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        first, dash, last = part.partition("-")
        try:
            if not part or not first.isdigit() or (dash and not last.isdigit()):
                raise ValueError
            span = range(int(first), int(last) + 1) if dash else [int(first)]
        except ValueError:
            raise SweepError(
                f"seeds: {part!r} is not a whole number or a range like 0-4 "
                f"(in {text!r}; write e.g. 0-4 or 0,2,5)"
            ) from None
        if dash and int(last) < int(first):
            raise SweepError(f"seeds: the range {part!r} runs backwards; write {last}-{first}")
        seeds.extend(span)
    return _check_seeds(seeds)


def _check_seeds(seeds: Sequence[Any]) -> list[int]:
    """The seeds as a list, or a SweepError for an empty list, a repeat or a non-number."""
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Sequence):
        raise SweepError(f"seeds: a list of whole numbers or text like '0-4', got {seeds!r}")
    if not seeds:
        raise SweepError("seeds: at least one seed")
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise SweepError(f"seeds: {s!r} is not a whole number >= 0")
    repeated = sorted({s for s in seeds if list(seeds).count(s) > 1})
    if repeated:
        raise SweepError(f"seeds: {', '.join(map(str, repeated))} given more than once")
    return list(seeds)


def _default_name() -> str:
    """sweep-<UTC date>-<time>, unique enough to label one sweep."""
    return "sweep-" + datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")


@dataclass(frozen=True)
class Run:
    """One planned job: configuration `config` with `seed`, as the spec it is submitted as."""

    config: int
    seed: int
    spec: JobSpec


@dataclass(frozen=True)
class Sweep:
    """A grid or random search over hyperparameters and seeds; each run is one dojo job.

    `hyperparams` and `env_params` are fixed in every run. `search` maps a hyperparameter to
    the values to try: a list (a grid axis, or the choices of a random draw) or, for a random
    search only, a range ``{"uniform" | "log_uniform" | "int_uniform": [low, high]}``.
    `random` None searches the whole grid; a number N draws N configurations, each value
    independently, from a generator seeded by `sweep_seed`. Every configuration runs once per
    seed in `seeds`. Runs are evaluated every `eval_every` steps (default a tenth of
    `steps`) on `eval_episodes` episodes (0: the server's 5); the last evaluation is the run's
    score. `patience` > 0 ends a run early after that many evaluations without an
    improvement of more than `min_delta` (the server's early stopping; its last evaluation
    still scores it), and `keep_checkpoints` N keeps each run's latest N checkpoints plus its
    best. `name` is the ``sweep`` label of every job (default ``sweep-<UTC time>``).
    """

    algo: str
    env: str
    steps: int
    search: Mapping[str, Any] = field(default_factory=dict)
    seeds: Sequence[int] = (0,)
    hyperparams: Mapping[str, Any] = field(default_factory=dict)
    env_params: Mapping[str, Any] = field(default_factory=dict)
    random: int | None = None
    sweep_seed: int = 0
    eval_every: int | None = None
    eval_episodes: int = 0
    stop_score: float | None = None
    patience: int = 0
    min_delta: float = 0.0
    keep_checkpoints: int = 0
    name: str = field(default_factory=_default_name)
    labels: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Checks every field, so a bad sweep fails before any job is submitted."""
        if not self.algo or not self.env:
            raise SweepError("algo and env are required (e.g. sac Pendulum-v1)")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise SweepError(f"steps: a whole number >= 1, got {self.steps!r}")
        if self.eval_every is not None and (
            not isinstance(self.eval_every, int) or not 1 <= self.eval_every <= self.steps
        ):
            raise SweepError(
                f"eval_every: a whole number from 1 to steps ({self.steps}), got "
                f"{self.eval_every!r}; a sweep scores each run by its last evaluation"
            )
        if not isinstance(self.eval_episodes, int) or self.eval_episodes < 0:
            raise SweepError(f"eval_episodes: a whole number >= 0, got {self.eval_episodes!r}")
        if self.random is not None and (
            isinstance(self.random, bool) or not isinstance(self.random, int) or self.random < 1
        ):
            raise SweepError(
                f"random: the number of configurations to draw, >= 1, got {self.random!r}"
            )
        if self.random is not None and not self.search:
            raise SweepError("random: a random search needs search entries to draw from")
        if self.stop_score is not None and (
            isinstance(self.stop_score, bool) or not isinstance(self.stop_score, (int, float))
        ):
            raise SweepError(f"stop_score: a number, got {self.stop_score!r}")
        for key in ("patience", "keep_checkpoints"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise SweepError(f"{key}: a whole number >= 0, got {value!r}")
        if (
            isinstance(self.min_delta, bool)
            or not isinstance(self.min_delta, (int, float))
            or not self.min_delta >= 0
        ):
            raise SweepError(f"min_delta: a number >= 0, got {self.min_delta!r}")
        if self.min_delta and not self.patience:
            raise SweepError("min_delta: only means something with patience > 0")
        if not isinstance(self.sweep_seed, int):
            raise SweepError(f"sweep_seed: a whole number, got {self.sweep_seed!r}")
        object.__setattr__(self, "seeds", tuple(_check_seeds(self.seeds)))
        if not isinstance(self.name, str) or not 1 <= len(self.name) <= 180:
            raise SweepError(f"name: 1 to 180 characters, got {self.name!r}")
        taken = sorted(set(self.labels) & set(SWEEP_LABELS))
        if taken:
            raise SweepError(f"labels: {', '.join(taken)} are set by the sweep itself")
        for key, value in self.hyperparams.items():
            if is_range(value):
                raise SweepError(
                    f"hyperparams.{key}: a range is a search entry; put it under search"
                )
        for key, values in self.search.items():
            self._axis(key, values)  # raises for a bad entry
            if key in self.hyperparams:
                raise SweepError(f"{key} is both fixed (hyperparams) and searched (search)")

    def _axis(self, key: str, values: Any) -> list[Any] | Range:
        """The search entry for `key`: its list of values, or its Range."""
        if isinstance(values, Mapping):
            span = _range(key, values)
            if self.random is None:
                raise SweepError(
                    f"search.{key}: a range ({json.dumps(values)}) needs a random search "
                    f"(random: N, or --random N); a grid takes a list of values"
                )
            return span
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
            raise SweepError(f"search.{key}: a non-empty list of values or a range, got {values!r}")
        return list(values)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "sweep") -> Sweep:
        """A sweep from a parsed sweep file (the keys of `FILE_KEYS`); `source` prefixes errors."""
        if not isinstance(data, Mapping):
            raise SweepError(f"{source}: a sweep file holds one object (a mapping of settings)")
        unknown = sorted(set(data) - set(FILE_KEYS))
        if unknown:
            raise SweepError(
                f"{source}: unknown key {', '.join(map(repr, unknown))}; "
                f"allowed: {', '.join(FILE_KEYS)}"
            )
        try:
            return cls(**cls._fields_from(data, source))
        except SweepError as e:
            raise SweepError(f"{source}: {e}") from None

    @staticmethod
    def _fields_from(data: Mapping[str, Any], source: str) -> dict[str, Any]:
        """`data`'s entries as Sweep's keyword arguments (seeds "0-4" parsed, nulls dropped)."""
        fields = dict(data)
        if isinstance(fields.get("seeds"), str):
            fields["seeds"] = parse_seeds(fields["seeds"])
        elif isinstance(fields.get("seeds"), int) and not isinstance(fields["seeds"], bool):
            fields["seeds"] = [fields["seeds"]]
        if fields.get("name") is None:
            fields.pop("name", None)
        for key in ("search", "hyperparams", "env_params", "labels"):
            if fields.get(key) is None:
                fields.pop(key, None)
            elif not isinstance(fields[key], Mapping):
                raise SweepError(f"{key}: a mapping of name to value, got {fields[key]!r}")
        for key in ("algo", "env", "steps"):
            if key not in fields:
                raise SweepError(f"{key} is required")
        return fields

    @classmethod
    def from_file(cls, path: str | Path, **overrides: Any) -> Sweep:
        """A sweep from a JSON file, or YAML (.yaml, .yml) when PyYAML is installed; keyword
        arguments replace the file's entries."""
        return cls.from_dict({**load_sweep_file(path), **overrides}, source=str(path))

    # -- the plan --------------------------------------------------------------------------

    def configurations(self) -> list[dict[str, Any]]:
        """The searched values of each configuration, by index: the grid's product (the last
        key varying fastest) or `random` seeded draws. No search: one empty configuration."""
        axes = {key: self._axis(key, values) for key, values in self.search.items()}
        if self.random is None:
            keys = list(axes)
            grid = itertools.product(*(axes[k] for k in keys))  # only lists without random
            return [dict(zip(keys, values, strict=True)) for values in grid]
        rng = random_module.Random(self.sweep_seed)
        return [
            {
                key: axis.draw(rng) if isinstance(axis, Range) else rng.choice(axis)
                for key, axis in axes.items()
            }
            for _ in range(self.random)
        ]

    @property
    def eval_every_steps(self) -> int:
        """The evaluation cadence: `eval_every`, else a tenth of the budget."""
        return self.eval_every if self.eval_every is not None else max(1, self.steps // 10)

    def runs(self) -> list[Run]:
        """Every configuration with every seed, seed by seed (all configurations with the
        first seed, then with the second...), each as the JobSpec it is submitted as."""
        configs = self.configurations()
        return [
            Run(index, seed, self._spec(index, values, seed))
            for seed in self.seeds
            for index, values in enumerate(configs)
        ]

    def _spec(self, index: int, values: Mapping[str, Any], seed: int) -> JobSpec:
        """The job of configuration `index` with `seed`."""
        return JobSpec(
            algo=self.algo,
            env=self.env,
            total_steps=self.steps,
            seed=seed,
            hyperparams={**self.hyperparams, **values},
            env_params=dict(self.env_params),
            stop_score=self.stop_score,
            name=f"{self.name} c{index} s{seed}",
            labels={**self.labels, "sweep": self.name, "config": str(index), "seed": str(seed)},
            eval_every_steps=self.eval_every_steps,
            eval_episodes=self.eval_episodes,
            patience=self.patience,
            min_delta=float(self.min_delta),
            keep_checkpoints=self.keep_checkpoints,
        )

    # -- running ---------------------------------------------------------------------------

    def run(
        self,
        clients: Sequence[Client],
        *,
        jobs_per_server: int | None = None,
        poll_interval: float = 0.5,
        progress: Callable[[str], None] | None = None,
    ) -> SweepResult:
        """Runs every run as a job on `clients` and returns the results once all have ended.

        Each run goes, in `runs()` order, to the server with the fewest of this sweep's
        unfinished jobs (ties: the first in `clients`). With `jobs_per_server` None all runs
        are submitted at once, so they spread round-robin and each server queues those beyond
        its ``--max-jobs`` (PENDING, started in submission order); with a number, a server
        gets a new run only while it has fewer unfinished ones, which balances the load when
        servers differ in speed. `progress` receives one line per submitted and ended job.

        Ctrl-C stops every unfinished job of the sweep (StopJob) and raises
        `SweepInterrupted`, whose `result` has what the runs reached. Any other error stops
        them too, then propagates. Refuses (SweepError) a name already used on a server.
        """
        return _Runner(self, clients, jobs_per_server, poll_interval, progress).run()


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """The settings in a sweep file: JSON, or YAML (.yaml, .yml; needs PyYAML)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SweepError(f"{path}: cannot read the sweep file: {e.strerror}") from None
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise SweepError(
                f"{path}: reading YAML needs PyYAML: pip install 'dojo-client[yaml]', "
                "or write the sweep as JSON"
            ) from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise SweepError(f"{path}: not valid YAML: {e}") from None
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise SweepError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise SweepError(f"{path}: a sweep file holds one object (a mapping of settings)")
    return data


# -- results -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunResult:
    """What one run reached: its job as it ended (None if never submitted) and evaluations."""

    run: Run
    address: str | None = None
    job: Job | None = None
    evaluations: tuple[EvaluationEvent, ...] = ()

    @property
    def final(self) -> EvaluationEvent | None:
        """The run's last evaluation, its score; None before the first."""
        return self.evaluations[-1] if self.evaluations else None


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and population standard deviation (numpy's default, as `dojo bench zoo`)."""
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))


@dataclass(frozen=True)
class ConfigResult:
    """One configuration's runs (one per seed) and their final evaluations."""

    index: int
    values: Mapping[str, Any]
    runs: tuple[RunResult, ...]

    @property
    def finals(self) -> list[EvaluationEvent]:
        """The last evaluation of every run that has one."""
        return [r.final for r in self.runs if r.final is not None]

    @property
    def n(self) -> int:
        """How many seeds have a final evaluation."""
        return len(self.finals)

    @property
    def mean(self) -> float | None:
        """Mean over seeds of the final evaluation's mean return (None with no evaluation)."""
        return mean_std([e.mean_return for e in self.finals])[0] if self.finals else None

    @property
    def std(self) -> float | None:
        """Population standard deviation over seeds of the final evaluations."""
        return mean_std([e.mean_return for e in self.finals])[1] if self.finals else None

    @property
    def steps(self) -> tuple[int, int] | None:
        """The lowest and highest step of the final evaluations (equal once all finished)."""
        steps = [e.total_steps for e in self.finals]
        return (min(steps), max(steps)) if steps else None

    def label(self) -> str:
        """``c<index>`` and the searched values, e.g. ``c1 learning_rate=0.0003``."""
        values = (f"{k}={format_value(v)}" for k, v in self.values.items())
        return " ".join([f"c{self.index}", *values])

    def curve(self) -> BandCurve | None:
        """Mean evaluation return over seeds at each evaluation step, with the band from the
        lowest to the highest seed (over the seeds that reached the step); None if no run
        evaluated."""
        by_step: dict[int, list[float]] = {}
        for r in self.runs:
            for e in r.evaluations:
                by_step.setdefault(e.total_steps, []).append(e.mean_return)
        if not by_step:
            return None
        steps = sorted(by_step)
        return BandCurve(
            label=f"{self.label()} (n={self.n})",
            steps=steps,
            mean=[sum(by_step[s]) / len(by_step[s]) for s in steps],
            low=[min(by_step[s]) for s in steps],
            high=[max(by_step[s]) for s in steps],
        )

    def note(self) -> str:
        """How the runs ended when not all SUCCEEDED: ``1 FAILED, 2 not run``."""
        counts: dict[str, int] = {}
        for r in self.runs:
            if r.job is not None:
                what = r.job.state.value
            else:  # never submitted, or its server could not say how it ended
                what = "not run" if r.address is None else "unknown"
            if what != JobState.SUCCEEDED.value:
                counts[what] = counts.get(what, 0) + 1
        return ", ".join(f"{n} {what}" for what, n in counts.items())


def format_value(value: Any) -> str:
    """A value as the table shows it: floats to 4 significant digits, lists as JSON."""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, str):
        return value
    return json.dumps(value, separators=(",", ":"))


def format_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], left: Sequence[int] = ()
) -> str:
    """Columns padded to their widest cell, two spaces apart: right-aligned but for the
    columns whose indices are in `left`."""
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]

    def line(row: Sequence[str]) -> str:
        cells = [
            cell.ljust(w) if i in left else cell.rjust(w)
            for i, (cell, w) in enumerate(zip(row, widths, strict=True))
        ]
        return "  ".join(cells).rstrip()

    return "\n".join(line(row) for row in [header, *rows])


@dataclass(frozen=True)
class SweepResult:
    """A sweep's results per configuration; `interrupted` when Ctrl-C stopped it early."""

    sweep: Sweep
    configs: tuple[ConfigResult, ...]
    interrupted: bool = False

    def ranked(self) -> list[ConfigResult]:
        """The configurations best first (highest mean final evaluation); unscored last."""
        return sorted(self.configs, key=lambda c: (c.mean is None, -(c.mean or 0.0), c.index))

    def best(self) -> ConfigResult | None:
        """The configuration with the highest mean final evaluation, if any has one."""
        ranked = self.ranked()
        return ranked[0] if ranked and ranked[0].mean is not None else None

    def table(self) -> str:
        """The final evaluations per configuration, best first: CONFIG, the searched values,
        N (seeds with an evaluation), MEAN and STD over seeds, STEPS, and a NOTE of runs
        that did not succeed."""
        keys = list(self.sweep.search)
        rows = []
        for c in self.ranked():
            low, high = c.steps or (None, None)
            steps = "-" if low is None else str(low) if low == high else f"{low}-{high}"
            rows.append(
                [str(c.index), *(format_value(c.values[k]) for k in keys), str(c.n),
                 "-" if c.mean is None else f"{c.mean:.2f}",
                 "-" if c.std is None else f"{c.std:.2f}", steps, c.note()]
            )  # fmt: skip
        header = ["CONFIG", *keys, "N", "MEAN", "STD", "STEPS", "NOTE"]
        return format_table(header, rows, left=[len(header) - 1])

    def curves(self) -> list[BandCurve]:
        """Each configuration's mean evaluation curve with its min-max band, by index."""
        return [curve for c in self.configs if (curve := c.curve()) is not None]

    def plot(self, path: str | Path) -> None:
        """Writes the curves as a PNG (one colour per configuration, `plot.SWEEP_COLORS`)."""
        title = f"{self.sweep.name}: {self.sweep.algo} on {self.sweep.env}, mean over seeds"
        plot_band_curves(self.curves(), path, title=title)


# -- the runner ----------------------------------------------------------------------------


@dataclass
class _Active:
    """A submitted run whose job has not been seen ended yet."""

    run: Run
    server: int
    job_id: str


class _Runner:
    """Submits a sweep's runs over several servers, polls them and collects the results."""

    #: How long a server may stay unreachable while its jobs are polled before giving up.
    UNREACHABLE_S = 60.0

    def __init__(
        self,
        sweep: Sweep,
        clients: Sequence[Client],
        jobs_per_server: int | None,
        poll_interval: float,
        progress: Callable[[str], None] | None,
    ) -> None:
        if not clients:
            raise SweepError("a sweep needs at least one server")
        if jobs_per_server is not None and jobs_per_server < 1:
            raise SweepError(f"jobs_per_server: at least 1, got {jobs_per_server}")
        self.sweep = sweep
        self.clients = list(clients)
        self.limit = jobs_per_server
        self.poll_interval = poll_interval
        self.say = progress or (lambda line: None)
        self.queue: deque[Run] = deque(sweep.runs())
        self.active: list[_Active] = []
        self.done: dict[tuple[int, int], RunResult] = {}
        self.unreachable_since: dict[int, float] = {}

    def run(self) -> SweepResult:
        """Runs the sweep to the end, or stops it on Ctrl-C or an error."""
        for client in self.clients:
            if client.list_jobs(labels={"sweep": self.sweep.name}, limit=1):
                raise SweepError(
                    f"the sweep name {self.sweep.name!r} is taken on {client.address} "
                    f"(dojo-client list --label sweep={self.sweep.name}); choose another name"
                )
        try:
            while self.queue or self.active:
                self._submit()
                time.sleep(self.poll_interval)
                self._poll()
        except KeyboardInterrupt:
            self._stop_active()
            raise SweepInterrupted(self._result(interrupted=True)) from None
        except BaseException:
            self._stop_active()
            raise
        return self._result(interrupted=False)

    def _load(self, server: int) -> int:
        return sum(1 for a in self.active if a.server == server)

    def _submit(self) -> None:
        """Submits queued runs, each to the least loaded server with room."""
        while self.queue:
            loads = [self._load(i) for i in range(len(self.clients))]
            room = [i for i, n in enumerate(loads) if self.limit is None or n < self.limit]
            if not room:
                return
            server = min(room, key=lambda i: loads[i])
            run = self.queue.popleft()
            client = self.clients[server]
            job = client.submit(run.spec)
            self.active.append(_Active(run, server, job.job_id))
            self.say(
                f"submitted {job.job_id} to {client.address}: config {run.config}, seed {run.seed}"
            )

    def _poll(self) -> None:
        """Collects the runs whose jobs ended, with one ListJobs per server."""
        for server in sorted({a.server for a in self.active}):
            client = self.clients[server]
            try:
                jobs = {j.job_id: j for j in client.list_jobs(labels={"sweep": self.sweep.name})}
            except Unavailable:
                since = self.unreachable_since.setdefault(server, time.monotonic())
                if time.monotonic() - since > self.UNREACHABLE_S:
                    raise
                continue
            self.unreachable_since.pop(server, None)
            for a in [a for a in self.active if a.server == server]:
                job = jobs.get(a.job_id) or client.get_job(a.job_id)
                if job.ended:
                    self._finish(a, job)

    def _finish(self, a: _Active, job: Job) -> None:
        """Records an ended run with its evaluations."""
        client = self.clients[a.server]
        evaluations = tuple(e for e in client.watch(a.job_id) if isinstance(e, EvaluationEvent))
        self.active.remove(a)
        result = RunResult(a.run, client.address, job, evaluations)
        self.done[(a.run.config, a.run.seed)] = result
        final = result.final
        score = (
            f"final evaluation {final.mean_return:.2f} at {final.total_steps} steps"
            if final
            else "no evaluation"
        )
        self.say(
            f"{job.job_id} on {client.address} (config {a.run.config}, seed {a.run.seed}): "
            f"{job.state.value}, {score}"
        )

    def _adopt_unseen(self) -> None:
        """Adds to `active` the sweep's unfinished jobs a server created but whose StartJob
        answer was lost to the interruption, found by their labels."""
        plan = {(str(r.config), str(r.seed)): r for r in self.sweep.runs()}
        known = {(a.server, a.job_id) for a in self.active}
        for server, client in enumerate(self.clients):
            try:
                jobs = client.list_jobs(labels={"sweep": self.sweep.name})
            except DojoError:
                continue  # unreachable: nothing to stop there that we could reach anyway
            for job in jobs:
                key = (job.spec.labels.get("config", ""), job.spec.labels.get("seed", ""))
                if not job.ended and (server, job.job_id) not in known and key in plan:
                    self.active.append(_Active(plan[key], server, job.job_id))

    def _stop_active(self) -> None:
        """Stops every unfinished job (in parallel; StopJob takes up to ~1.5 s) and records it."""
        self.queue.clear()
        self._adopt_unseen()
        if not self.active:
            return
        self.say(f"stopping {len(self.active)} unfinished jobs")

        def stop(a: _Active) -> tuple[_Active, Job | None]:
            client = self.clients[a.server]
            try:
                return a, client.stop_job(a.job_id)
            except FailedPrecondition:  # it ended meanwhile
                return a, client.get_job(a.job_id)
            except DojoError as e:
                self.say(
                    f"could not stop {a.job_id} on {client.address}: {e.code_name}: {e.message}"
                )
                return a, None

        with ThreadPoolExecutor(max_workers=min(16, len(self.active))) as pool:
            stopped = list(pool.map(stop, list(self.active)))
        for a, job in stopped:
            if job is not None and job.ended:
                try:
                    self._finish(a, job)
                    continue
                except DojoError:
                    pass
            self.active.remove(a)
            self.done[(a.run.config, a.run.seed)] = RunResult(
                a.run, self.clients[a.server].address, job
            )

    def _result(self, interrupted: bool) -> SweepResult:
        """The results so far, one ConfigResult per configuration, runs in seed order."""
        by_config: dict[int, list[RunResult]] = {}
        for run in self.sweep.runs():
            result = self.done.get((run.config, run.seed), RunResult(run))
            by_config.setdefault(run.config, []).append(result)
        configs = self.sweep.configurations()
        return SweepResult(
            self.sweep,
            tuple(
                ConfigResult(i, configs[i], tuple(runs)) for i, runs in sorted(by_config.items())
            ),
            interrupted,
        )


__all__ = [
    "ConfigResult",
    "RANGE_KINDS",
    "Range",
    "Run",
    "RunResult",
    "Sweep",
    "SweepError",
    "SweepInterrupted",
    "SweepResult",
    "format_table",
    "format_value",
    "is_range",
    "load_sweep_file",
    "mean_std",
    "parse_seeds",
]
