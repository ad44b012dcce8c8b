"""Planning a sweep, offline: the grid, random draws, seeds, files, command-line overrides,
the results table, and the errors for bad input (no server needed)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from dojo_client import (
    ConfigResult,
    EvaluationEvent,
    Job,
    JobState,
    RunResult,
    Sweep,
    SweepError,
    SweepResult,
    parse_seeds,
)
from dojo_client.cli import main, parse_choices
from dojo_client.sweep import Run

from helpers import TINY_SAC


def _sweep(**kw: object) -> Sweep:
    fields: dict = {"algo": "sac", "env": "Pendulum-v1", "steps": 3000, "name": "t", **kw}
    return Sweep(**fields)


def test_grid_is_the_product_with_the_last_key_fastest() -> None:
    sweep = _sweep(search={"learning_rate": [1e-3, 3e-4], "batch_size": [64, 256]})
    assert sweep.configurations() == [
        {"learning_rate": 1e-3, "batch_size": 64},
        {"learning_rate": 1e-3, "batch_size": 256},
        {"learning_rate": 3e-4, "batch_size": 64},
        {"learning_rate": 3e-4, "batch_size": 256},
    ]
    assert _sweep().configurations() == [{}]  # no search: the seeds of one configuration


def test_runs_go_seed_by_seed_with_labels_and_the_fixed_values() -> None:
    sweep = _sweep(
        search={"learning_rate": [1e-3, 3e-4]},
        seeds=[0, 5],
        hyperparams=TINY_SAC,
        env_params={"g": 9.81},
        labels={"team": "rl"},
    )
    runs = sweep.runs()
    assert [(r.config, r.seed) for r in runs] == [(0, 0), (1, 0), (0, 5), (1, 5)]
    spec = runs[3].spec
    assert (spec.algo, spec.env, spec.total_steps, spec.seed) == ("sac", "Pendulum-v1", 3000, 5)
    assert spec.hyperparams == {**TINY_SAC, "learning_rate": 3e-4}
    assert spec.env_params == {"g": 9.81}
    assert spec.labels == {"team": "rl", "sweep": "t", "config": "1", "seed": "5"}
    assert spec.name == "t c1 s5"
    assert spec.eval_every_steps == 300  # a tenth of the budget by default
    assert _sweep(eval_every=1000).runs()[0].spec.eval_every_steps == 1000


def test_random_search_is_reproducible_and_stays_in_its_ranges() -> None:
    search = {
        "learning_rate": {"log_uniform": [1e-4, 1e-2]},
        "tau": {"uniform": [0.001, 0.05]},
        "batch_size": {"int_uniform": [32, 256]},
        "net_arch": [[64, 64], [256, 256]],
    }
    configs = _sweep(search=search, random=20, sweep_seed=3).configurations()
    assert configs == _sweep(search=search, random=20, sweep_seed=3).configurations()
    assert configs != _sweep(search=search, random=20, sweep_seed=4).configurations()
    assert len(configs) == 20
    for c in configs:
        assert 1e-4 <= c["learning_rate"] <= 1e-2
        assert 0.001 <= c["tau"] <= 0.05
        assert isinstance(c["batch_size"], int) and 32 <= c["batch_size"] <= 256
        assert c["net_arch"] in ([64, 64], [256, 256])
    # Log-uniform: about as many draws below the geometric middle (1e-3) as above.
    below = sum(c["learning_rate"] < 1e-3 for c in configs)
    assert 4 <= below <= 16, below
    # A random search over lists only draws from them, with replacement.
    drawn = _sweep(search={"gamma": [0.9, 0.99]}, random=8).configurations()
    assert {c["gamma"] for c in drawn} <= {0.9, 0.99} and len(drawn) == 8


@pytest.mark.parametrize(
    ("text", "seeds"),
    [("0-4", [0, 1, 2, 3, 4]), ("0,2,5", [0, 2, 5]), ("0-2,7", [0, 1, 2, 7]), ("3", [3]),
     (" 1 , 4-5 ", [1, 4, 5])],
)  # fmt: skip
def test_seeds_ranges_and_lists(text: str, seeds: list[int]) -> None:
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("4-0", "seeds: the range '4-0' runs backwards; write 0-4"),
        ("a", "seeds: 'a' is not a whole number or a range like 0-4"),
        ("0-", "seeds: '0-' is not a whole number"),
        ("-1", "seeds: '-1' is not a whole number"),
        ("", "seeds: '' is not a whole number"),
        ("0-2,1", "seeds: 1 given more than once"),
    ],
)
def test_bad_seeds_say_what_is_wrong(text: str, message: str) -> None:
    with pytest.raises(SweepError) as e:
        parse_seeds(text)
    assert str(e.value).startswith(message), str(e.value)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"search": {"learning_rate": {"log_uniform": [1e-4, 1e-3]}}},
         "search.learning_rate: a range ({\"log_uniform\": [0.0001, 0.001]}) needs a random "
         "search"),
        ({"search": {"learning_rate": {"log_uniform": [0, 1e-3]}}, "random": 2},
         "search.learning_rate: log_uniform needs 0 < low"),
        ({"search": {"tau": {"uniform": [0.1, 0.01]}}, "random": 2},
         "search.tau: uniform needs low < high, got [0.1, 0.01]"),
        ({"search": {"tau": {"normal": [0, 1]}}, "random": 2},
         "search.tau: a range is one of uniform, log_uniform, int_uniform"),
        ({"search": {"batch_size": {"int_uniform": [32.5, 64]}}, "random": 2},
         "search.batch_size: int_uniform needs whole bounds"),
        ({"search": {"gamma": []}}, "search.gamma: a non-empty list of values or a range"),
        ({"search": {"gamma": 0.99}}, "search.gamma: a non-empty list of values or a range"),
        ({"search": {"gamma": [0.9]}, "hyperparams": {"gamma": 0.99}},
         "gamma is both fixed (hyperparams) and searched (search)"),
        ({"hyperparams": {"tau": {"uniform": [0, 1]}}},
         "hyperparams.tau: a range is a search entry; put it under search"),
        ({"labels": {"seed": "x"}}, "labels: seed are set by the sweep itself"),
        ({"steps": 0}, "steps: a whole number >= 1, got 0"),
        ({"eval_every": 0}, "eval_every: a whole number from 1 to steps (3000), got 0"),
        ({"random": 0}, "random: the number of configurations to draw, >= 1, got 0"),
        ({"random": 3}, "random: a random search needs search entries to draw from"),
        ({"seeds": []}, "seeds: at least one seed"),
        ({"stop_score": "high"}, "stop_score: a number, got 'high'"),
        ({"name": "x" * 181}, "name: 1 to 180 characters"),
        ({"patience": -1}, "patience: a whole number >= 0, got -1"),
        ({"patience": 3, "min_delta": -1.0}, "min_delta: a number >= 0, got -1.0"),
        ({"min_delta": 5.0}, "min_delta: only means something with patience > 0"),
        ({"keep_checkpoints": 1.5}, "keep_checkpoints: a whole number >= 0, got 1.5"),
    ],
)  # fmt: skip
def test_bad_sweeps_fail_when_built_naming_the_field(fields: dict, message: str) -> None:
    with pytest.raises(SweepError) as e:
        _sweep(**fields)
    assert str(e.value).startswith(message), str(e.value)


def test_a_json_file_and_command_line_overrides(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "sweep.json"
    path.write_text(
        json.dumps(
            {
                "name": "from-file",
                "algo": "sac",
                "env": "Pendulum-v1",
                "steps": 3000,
                "seeds": "0-1",
                "hyperparams": {"net_arch": [32, 32], "batch_size": 64},
                "search": {"learning_rate": [1e-3, 3e-4], "tau": [0.005, 0.02]},
            }
        )
    )
    sweep = Sweep.from_file(path)
    assert (sweep.name, sweep.seeds, len(sweep.runs())) == ("from-file", (0, 1), 8)
    assert Sweep.from_file(path, steps=5000, seeds=[7]).runs()[0].spec.total_steps == 5000

    # --set replaces the file's entry for its key: batch_size becomes searched, tau fixed.
    argv = ["sweep", "-f", str(path), "--set", "batch_size=64,256", "--set", "tau=0.01",
            "--seeds", "3", "--dry-run"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("# sweep from-file: 4 configurations x 1 seeds = 4 runs of sac")
    assert out[1] == '# fixed: {"net_arch": [32, 32], "tau": 0.01}'
    assert out[3].split() == ["RUN", "CONFIG", "SEED", "SERVER", "learning_rate", "batch_size"]
    assert [line.split()[4:] for line in out[4:]] == [
        ["0.001", "64"], ["0.001", "256"], ["0.0003", "64"], ["0.0003", "256"]
    ]  # fmt: skip


def test_a_yaml_file(tmp_path: Path) -> None:
    pytest.importorskip("yaml", reason="YAML sweep files need PyYAML (the yaml extra)")
    path = tmp_path / "sweep.yaml"
    path.write_text(
        "algo: td3\nenv: Pendulum-v1\nsteps: 2000\nseeds: [1, 2]\nrandom: 3\nsweep_seed: 9\n"
        "search:\n  learning_rate: {log_uniform: [1.0e-4, 1.0e-3]}\n"
    )
    sweep = Sweep.from_file(path)
    assert (sweep.algo, sweep.random, sweep.seeds) == ("td3", 3, (1, 2))
    assert len(sweep.runs()) == 6


def test_bad_files_name_the_file_and_the_key(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_text('{"algo": "sac", "env": "Pendulum-v1", "steps": 10, "lr": [1]}')
    with pytest.raises(SweepError, match=r"s\.json: unknown key 'lr'; allowed: name, algo"):
        Sweep.from_file(path)
    path.write_text('{"algo": "sac", "env": "Pendulum-v1"')
    with pytest.raises(SweepError, match=r"s\.json: not valid JSON"):
        Sweep.from_file(path)
    path.write_text('{"algo": "sac", "env": "Pendulum-v1", "steps": 10, "seeds": "2-1"}')
    with pytest.raises(SweepError, match=r"s\.json: seeds: the range '2-1' runs backwards"):
        Sweep.from_file(path)
    with pytest.raises(SweepError, match=r"missing\.json: cannot read the sweep file"):
        Sweep.from_file(tmp_path / "missing.json")


def test_parse_choices_reads_comma_separated_values() -> None:
    assert parse_choices("learning_rate=1e-3,3e-4") == ("learning_rate", [1e-3, 3e-4])
    assert parse_choices("net_arch=[64,64],[256,256]") == ("net_arch", [[64, 64], [256, 256]])
    assert parse_choices("net_arch=[64,64]") == ("net_arch", [[64, 64]])
    assert parse_choices("ent_coef=auto,0.1") == ("ent_coef", ["auto", 0.1])
    assert parse_choices('tau={"uniform":[0.001,0.01]}') == ("tau", [{"uniform": [0.001, 0.01]}])


def test_cli_usage_errors_are_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    base = ["sweep", "sac", "Pendulum-v1", "--steps", "1000", "--dry-run"]
    cases = [
        (base + ["--seeds", "5-1"], "dojo-client: seeds: the range '5-1' runs backwards"),
        (base + ["--set", 'lr={"log_uniform":[1e-4,1e-3]}'],
         "dojo-client: sweep: search.lr: a range"),
        (["sweep", "sac", "--steps", "10"], "dojo-client: sweep: ENV is required"),
        (["sweep", "sac", "Pendulum-v1"], "dojo-client: sweep: --steps N is required"),
        (base + ["--random", "0"], "dojo-client: sweep: random: the number of configurations"),
        (["sweep", "-f", "/nonexistent/s.json"], "dojo-client: /nonexistent/s.json: cannot read"),
        (["--address", "a:1", "--address", "b:2", "list"],
         "dojo-client: list talks to one server; only sweep takes several --address"),
    ]  # fmt: skip
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith(message) and err.count("\n") == 1, (argv, err)


def _evaluations(*points: tuple[int, float]) -> tuple[EvaluationEvent, ...]:
    return tuple(EvaluationEvent(step, 2, mean, 1.0) for step, mean in points)


def _ended(run: Run, state: JobState) -> Job:
    """The job of `run` as it ended, with only what the table reads filled in."""
    return Job(
        "job-1", run.spec, state, "", {}, run.spec.total_steps, 15, None, None, None, 0, 0,
        None, None, None,
    )  # fmt: skip


def test_results_table_and_curves_from_evaluations() -> None:
    sweep = _sweep(search={"learning_rate": [1e-3, 3e-4]}, seeds=[0, 1, 2])
    runs = {(r.config, r.seed): r for r in sweep.runs()}
    finals = {0: [-900.0, -1000.0, -1100.0], 1: [-300.0, -500.0]}
    configs = []
    for index in (0, 1):
        results = []
        for seed in (0, 1, 2):
            if seed < len(finals[index]):
                evals = _evaluations((1500, -1400.0 + seed), (3000, finals[index][seed]))
                run = runs[(index, seed)]
                state = JobState.STOPPED if (index, seed) == (0, 2) else JobState.SUCCEEDED
                results.append(RunResult(run, "a:1", _ended(run, state), evals))
            else:
                results.append(RunResult(runs[(index, seed)]))  # never submitted
        configs.append(ConfigResult(index, sweep.configurations()[index], tuple(results)))
    result = SweepResult(sweep, tuple(configs))

    best = result.best()
    assert best is not None and best.index == 1
    assert (best.n, best.mean, best.std, best.steps) == (2, -400.0, 100.0, (3000, 3000))
    worst = configs[0]
    assert worst.mean == -1000.0 and math.isclose(worst.std or 0, math.sqrt(20000 / 3))
    lines = result.table().splitlines()
    assert lines[0].split() == ["CONFIG", "learning_rate", "N", "MEAN", "STD", "STEPS", "NOTE"]
    assert lines[1].split() == ["1", "0.0003", "2", "-400.00", "100.00", "3000", "1", "not", "run"]
    assert lines[2].split() == ["0", "0.001", "3", "-1000.00", "81.65", "3000", "1", "STOPPED"]

    curve = worst.curve()
    assert curve is not None
    assert list(curve.steps) == [1500, 3000]
    assert list(curve.mean) == [-1399.0, -1000.0]
    assert (list(curve.low), list(curve.high)) == ([-1400.0, -1100.0], [-1398.0, -900.0])
    assert curve.label == "c0 learning_rate=0.001 (n=3)"
    assert [c.label for c in result.curves()] == [
        "c0 learning_rate=0.001 (n=3)", "c1 learning_rate=0.0003 (n=2)"
    ]  # fmt: skip


def test_early_stopping_and_retention_reach_every_run_spec() -> None:
    sweep = _sweep(search={"learning_rate": [1e-3, 3e-4]}, seeds=[0, 1], patience=3,
                   min_delta=5.0, keep_checkpoints=2)  # fmt: skip
    specs = [run.spec for run in sweep.runs()]
    assert len(specs) == 4
    assert {(s.patience, s.min_delta, s.keep_checkpoints) for s in specs} == {(3, 5.0, 2)}
    assert all(s.eval_every_steps == 300 for s in specs), "a sweep always evaluates"


def test_the_command_line_sets_early_stopping_for_a_sweep() -> None:
    from dojo_client.cli import build_parser, sweep_from_args

    argv = ["sweep", "sac", "Pendulum-v1", "--steps", "3000", "--set", "learning_rate=1e-3,3e-4",
            "--patience", "4", "--min-delta", "2.5", "--keep-checkpoints", "1"]  # fmt: skip
    sweep = sweep_from_args(build_parser().parse_args(argv))
    assert (sweep.patience, sweep.min_delta, sweep.keep_checkpoints) == (4, 2.5, 1)
    unset = sweep_from_args(build_parser().parse_args(argv[:7]))
    assert (unset.patience, unset.min_delta, unset.keep_checkpoints) == (0, 0.0, 0)
