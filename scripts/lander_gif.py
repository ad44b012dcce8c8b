#!/usr/bin/env python3
"""Makes docs/lunar-lander.gif: trains PPO on LunarLanderContinuous-v3 with the zoo preset on
`dojo serve` (target/release/dojo, a temporary data directory), then renders the best
checkpoint's policy with RenderEpisode as a GIF. The episode shown is the first of seeds
0, 1, 2, ... whose return reaches `--min-return`, and the script prints every return it tried,
so the picture is a landing the policy makes, not a staged one.

Under a minute of training on one core here (1M steps). Run from the repository root with
the test venv:
    .venv/bin/python scripts/lander_gif.py [--steps 1000000] [--seed 2] [--out docs/lunar-lander.gif]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "clients/python/tests"))

from dojo_client import Client, JobState  # noqa: E402
from dojo_server import DojoServer  # noqa: E402

ENV = "LunarLanderContinuous-v3"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="PPO's zoo budget")
    parser.add_argument("--seed", type=int, default=2, help="seed of the training run")
    parser.add_argument("--min-return", type=float, default=200.0)
    parser.add_argument("--tries", type=int, default=20, help="episode seeds to try at most")
    parser.add_argument("--width", type=int, default=360)
    parser.add_argument("--out", type=Path, default=REPO / "docs/lunar-lander.gif")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        server = DojoServer(Path(tmp) / "data").start()
        try:
            with Client(server.address, timeout=60) as client:
                started = time.monotonic()
                job = client.start_job(
                    "ppo", ENV, args.steps, seed=args.seed, name="lander-gif",
                    eval_every_steps=50_000, eval_episodes=10,
                )
                job = client.wait(job.job_id)
                minutes = (time.monotonic() - started) / 60
                if job.state is not JobState.SUCCEEDED:
                    print(f"{job.job_id} ended {job.state.name}: {job.reason}", file=sys.stderr)
                    return 1
                last = job.last_evaluation
                print(
                    f"trained {job.steps_done} steps in {minutes:.1f} min; last evaluation "
                    f"{last.mean_return:.1f} +- {last.std_return:.1f}" if last else "no evaluation"
                )
                for seed in range(args.tries):
                    episode = client.render(job.job_id, policy="best", seed=seed)
                    landed = episode.terminated and episode.episode_return >= args.min_return
                    print(
                        f"seed {seed}: return {episode.episode_return:.1f} in {episode.steps} "
                        f"steps{' (shown)' if landed else ''}"
                    )
                    if landed:
                        gif = client.render(
                            job.job_id, policy="best", seed=seed, gif=True, width=args.width
                        ).gif
                        args.out.write_bytes(gif)
                        print(f"wrote {args.out} ({len(gif) // 1024} KiB)")
                        return 0
                print(f"no episode reached {args.min_return}", file=sys.stderr)
                return 1
        finally:
            server.stop()


if __name__ == "__main__":
    sys.exit(main())
