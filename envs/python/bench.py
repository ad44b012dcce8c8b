"""Steps per second from Python: dojo_envs single and vectorised, Gymnasium's and EnvPool's.

Not a test: prints one JSON object. Each figure is environment steps per second (for a
vectorised env, ``num_envs`` steps per call) over random actions drawn beforehand, resetting
single envs when an episode ends (vectorised ones reset themselves). Run on one core as
``taskset -c 0 python envs/python/bench.py``. ``--suite`` picks what to measure, so each part
can run in the Python environment that has it (Gymnasium's LunarLander needs box2d):

    taskset -c 0 .venv/bin/python envs/python/bench.py --suite dojo
    taskset -c 0 python envs/python/bench.py --suite gymnasium
    taskset -c 0 python envs/python/bench.py --suite envpool
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

IDS = ("Pendulum-v1", "CartPole-v1", "LunarLanderContinuous-v3")
ACTION_ROWS = 1024


def timed(step: Callable[[int], None], seconds: float) -> tuple[int, float]:
    """Calls ``step(i)`` for ``seconds`` (after a short warm-up); returns calls and time."""
    for i in range(100):
        step(i)
    calls, started = 0, time.perf_counter()
    deadline = started + seconds
    while True:
        for _ in range(100):
            step(calls)
            calls += 1
        now = time.perf_counter()
        if now >= deadline:
            return calls, now - started


def single_rate(env: Any, actions: np.ndarray, seconds: float) -> float:
    """Steps per second of one Gymnasium-style environment."""
    env.reset(seed=0)

    def step(i: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[i % len(actions)])
        if terminated or truncated:
            env.reset()

    calls, elapsed = timed(step, seconds)
    return calls / elapsed


def vector_rate(venv: Any, actions: np.ndarray, num_envs: int, seconds: float) -> float:
    """Steps per second of a vectorised environment (all copies counted)."""
    venv.reset(seed=0)
    calls, elapsed = timed(lambda i: venv.step(actions[i % len(actions)]), seconds)
    return calls * num_envs / elapsed


def random_actions(space: Any, rows: int, seed: int = 0) -> np.ndarray:
    """``rows`` samples of ``space``, drawn before timing."""
    space.seed(seed)
    return np.stack([space.sample() for _ in range(rows)])


def dojo(num_envs: int, seconds: float) -> dict[str, Any]:
    """dojo_envs through gymnasium.make (with its wrappers) and make_vec."""
    import gymnasium

    import dojo_envs

    out: dict[str, Any] = {}
    for env_id in IDS:
        env = gymnasium.make(f"dojo/{env_id}")
        single = single_rate(env, random_actions(env.action_space, ACTION_ROWS), seconds)
        venv = dojo_envs.make_vec(env_id, num_envs)
        actions = random_actions(venv.action_space, ACTION_ROWS // 8)
        out[env_id] = {
            "single": round(single),
            f"make_vec_{num_envs}": round(vector_rate(venv, actions, num_envs, seconds)),
        }
    return out


def gymnasium_own(seconds: float) -> dict[str, Any]:
    """Gymnasium's own environments via gymnasium.make (CartPole-v1 there is discrete)."""
    import gymnasium

    out: dict[str, Any] = {"version": gymnasium.__version__}
    for env_id in IDS:
        try:
            env = gymnasium.make(env_id)
        except Exception as e:  # box2d missing is reported, not fatal
            out[env_id] = f"unavailable: {e}"
            continue
        actions = random_actions(env.action_space, ACTION_ROWS)
        out[env_id] = {"single": round(single_rate(env, actions, seconds))}
    return out


def envpool_own(num_envs: int, seconds: float) -> dict[str, Any]:
    """EnvPool's environments, ``num_envs`` per pool, one thread (synchronous mode)."""
    import envpool

    out: dict[str, Any] = {"version": envpool.__version__}
    for env_id in IDS:
        try:
            venv = envpool.make_gymnasium(env_id, num_envs=num_envs, num_threads=1, seed=0)
        except Exception as e:  # an id EnvPool lacks is reported
            out[env_id] = f"unavailable: {e}"
            continue
        # EnvPool's action_space is one env's: draw a row per env.
        flat = random_actions(venv.action_space, ACTION_ROWS // 8 * num_envs)
        actions = flat.reshape(ACTION_ROWS // 8, num_envs, *flat.shape[1:])
        venv.reset()
        calls, elapsed = timed(lambda i, v=venv, a=actions: v.step(a[i % len(a)]), seconds)
        out[env_id] = {f"vec_{num_envs}": round(calls * num_envs / elapsed)}
    return out


def main() -> None:
    """Parses the arguments, runs the chosen suites and prints the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", choices=("dojo", "gymnasium", "envpool", "all"), default="all")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=3.0, help="per measurement")
    args = parser.parse_args()
    report: dict[str, Any] = {
        "unit": "environment steps per second",
        "python": platform.python_version(),
        "num_envs": args.num_envs,
        "seconds_per_figure": args.seconds,
    }
    if args.suite in ("dojo", "all"):
        report["dojo_envs"] = dojo(args.num_envs, args.seconds)
    if args.suite in ("gymnasium", "all"):
        report["gymnasium"] = gymnasium_own(args.seconds)
    if args.suite in ("envpool", "all"):
        try:
            report["envpool"] = envpool_own(args.num_envs, args.seconds)
        except ImportError as e:
            report["envpool"] = f"not installed: {e}"
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
