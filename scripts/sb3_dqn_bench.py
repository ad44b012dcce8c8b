"""SB3's DQN with rl-baselines3-zoo's hyperparams/dqn.yml preset; prints one JSON line."""
import json, sys, time
import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN

torch.set_num_threads(1)
env_id, steps, seed = sys.argv[1], int(float(sys.argv[2])), int(sys.argv[3])
presets = {
    "CartPole-v1": dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100000, learning_starts=1000,
                        gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                        exploration_fraction=0.16, exploration_final_eps=0.04,
                        policy_kwargs=dict(net_arch=[256, 256])),
    "LunarLander-v3": dict(learning_rate=6.3e-4, batch_size=128, buffer_size=50000, learning_starts=0,
                           gamma=0.99, target_update_interval=250, train_freq=4, gradient_steps=-1,
                           exploration_fraction=0.12, exploration_final_eps=0.1,
                           policy_kwargs=dict(net_arch=[256, 256])),
}
env = gym.make(env_id)
model = DQN("MlpPolicy", env, seed=seed, device="cpu", **presets[env_id])
t0 = time.perf_counter()
model.learn(total_timesteps=steps)
wall = time.perf_counter() - t0
eval_env = gym.make(env_id)
returns = []
for ep in range(10):
    obs, _ = eval_env.reset(seed=1000 + ep)
    done, ret = False, 0.0
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, _ = eval_env.step(action)
        ret += r
        done = term or trunc
    returns.append(ret)
print(json.dumps(dict(impl="sb3", env=env_id, steps=steps, seed=seed, wall_s=wall,
                      steps_per_s=steps / wall, eval_mean=float(np.mean(returns)),
                      eval_std=float(np.std(returns)))))
