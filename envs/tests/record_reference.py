"""Records the reference transitions of MountainCar-v0 and Acrobot-v1 from Gymnasium itself,
for `envs/tests/classic_reference.rs`: `python envs/tests/record_reference.py` with
Gymnasium 1.x installed (`pip install "gymnasium>=1.0"`) writes the two CSV files in
`envs/tests/data/`. Every float is written with `repr`, so the files hold Gymnasium's float64
states exactly (and its float32 observations exactly as float32).

Actions are drawn uniformly from the discrete action space with a fixed seed; each episode
runs until it terminates or reaches the rows it is given, whichever comes first.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

OUT = Path(__file__).resolve().parent / "data"


def record(env_id: str, path: Path, episodes: int, steps: int, seed: int) -> int:
    env = gym.make(env_id).unwrapped  # the raw dynamics: no time limit, no checks
    rng = np.random.default_rng(seed)
    rows = 0
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        n = None
        for episode in range(episodes):
            env.reset(seed=seed + episode)
            state = np.asarray(env.state, dtype=np.float64)
            if n is None:
                n = len(state)
                w.writerow(
                    [f"s{i}" for i in range(n)]
                    + ["action", "reward", "terminated"]
                    + [f"next_s{i}" for i in range(n)]
                    + [f"obs{i}" for i in range(env.observation_space.shape[0])]
                )
            for _ in range(steps):
                action = int(rng.integers(env.action_space.n))
                state = write_step(w, env, state, action)
                rows += 1
                if state is None:
                    break
        # States random play rarely reaches: the walls, the speed limits, the goal. Each
        # with every action.
        for probe in PROBES[env_id]:
            for action in range(env.action_space.n):
                env.state = np.array(probe, dtype=np.float64)
                write_step(w, env, np.array(probe, dtype=np.float64), action)
                rows += 1
    return rows


#: Edge states per environment: MountainCar at the left wall moving left, at the right edge,
#: at and near the goal; Acrobot at its speed limits and next to its terminal height.
PROBES = {
    "MountainCar-v0": [
        (-1.2, -0.01), (-1.19, -0.05), (-1.2, 0.0), (0.59, 0.07), (0.6, 0.05),
        (0.49, 0.02), (0.5, 0.0), (0.499, 0.001), (-0.5, 0.07), (-0.5, -0.07),
    ],
    "Acrobot-v1": [
        (0.0, 0.0, 12.5, 28.0), (0.0, 0.0, -12.5, -28.0), (3.1, 0.05, 0.0, 0.0),
        (3.0, 0.2, 1.0, -1.0), (-3.1, -0.1, 2.0, 3.0), (1.5, -1.5, 5.0, -8.0),
    ],
}


def write_step(w, env, state, action: int):
    """Steps `env` from `state` (already its state) with `action` and writes the row; returns
    the next state, or None if the step terminated."""
    obs, reward, terminated, _, _ = env.step(action)
    nxt = np.asarray(env.state, dtype=np.float64)
    w.writerow(
        [repr(float(x)) for x in state]
        + [action, repr(float(reward)), int(terminated)]
        + [repr(float(x)) for x in nxt]
        + [repr(float(x)) for x in np.asarray(obs, dtype=np.float32)]
    )
    return None if terminated else nxt


def main() -> int:
    OUT.mkdir(exist_ok=True)
    print("gymnasium", gym.__version__)
    for env_id, name, episodes, steps in [
        ("MountainCar-v0", "mountain_car_v0_transitions.csv", 6, 100),
        ("Acrobot-v1", "acrobot_v1_transitions.csv", 5, 80),
    ]:
        rows = record(env_id, OUT / name, episodes, steps, seed=2026)
        print(f"{env_id}: {rows} rows -> {OUT / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
