"""Stable-Baselines3 PPO learns dojo's CartPole-v1 from Python within a small budget.

dojo's CartPole-v1 pushes the cart with a continuous force (action Box(-1, 1)), so PPO learns
a Gaussian policy. Hyperparameters are rl-baselines3-zoo's CartPole-v1 PPO (8 envs,
n_steps 32, batch 256, gae_lambda 0.8, gamma 0.98, 20 epochs, linear learning rate 1e-3 and
clip range 0.2 schedules) with the budget cut from 100k to 60k steps; one torch thread, seed 0.
Measured here (taskset -c 0): 60k steps in 21 s, evaluation mean 500 +- 0 over 10 episodes
(the threshold, 400, leaves margin; 500 is the time limit).
"""

from __future__ import annotations

import time

import gymnasium
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import dojo_envs  # noqa: F401 (registers the dojo/ ids)

BUDGET = 60_000


def linear(start: float):
    """rl-zoo's ``lin_`` schedule: from ``start`` down to 0 over training."""
    return lambda progress: progress * start


def test_ppo_solves_cartpole():
    torch.set_num_threads(1)
    env = make_vec_env("dojo/CartPole-v1", n_envs=8, seed=0)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=32,
        batch_size=256,
        gae_lambda=0.8,
        gamma=0.98,
        n_epochs=20,
        ent_coef=0.0,
        learning_rate=linear(1e-3),
        clip_range=linear(0.2),
        seed=0,
        device="cpu",
        verbose=0,
    )
    started = time.perf_counter()
    model.learn(total_timesteps=BUDGET)
    elapsed = time.perf_counter() - started
    eval_env = Monitor(gymnasium.make("dojo/CartPole-v1"))
    eval_env.reset(seed=1000)
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
    print(f"PPO dojo/CartPole-v1: {BUDGET} steps in {elapsed:.0f} s, eval {mean:.1f} +- {std:.1f}")
    assert mean >= 400, (mean, std)
