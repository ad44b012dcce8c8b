"""Bit-for-bit equivalence of the Python environments with the Rust ones.

The Rust example ``python_trajectories`` records, for every environment, a seed, random actions
and every observation, reward and flag as bit patterns; here the Python environments replay the
actions with the same seed and must reproduce every float32 observation and float64 reward
exactly.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import dojo_envs


def f32(bits) -> np.ndarray:
    """float32 values from their bit patterns."""
    return np.asarray(bits, dtype=np.uint32).view(np.float32)


def f64(bits) -> np.ndarray:
    """float64 values from their bit patterns."""
    return np.asarray(bits, dtype=np.uint64).view(np.float64)


def flat(obs) -> np.ndarray:
    """A goal env's observation dict joined back into dojo's flat layout."""
    if isinstance(obs, dict):
        return np.concatenate([obs["observation"], obs["achieved_goal"], obs["desired_goal"]])
    return obs


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal as bit patterns (so -0.0 against 0.0 or a NaN would count as different)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def limit_of(recording) -> dict:
    """The time limit the Rust side recorded with, where it set one.

    It is a keyword of both ``gymnasium.make`` (whose TimeLimit applies it) and ``make_vec``
    (which passes it to the Rust env).
    """
    limit = recording["max_episode_steps"]
    return {} if limit is None else {"max_episode_steps": limit}


def action(env, recorded: np.ndarray):
    """A recorded action as the env takes it: the float array, or a discrete space's integer."""
    if isinstance(env.action_space, gymnasium.spaces.Discrete):
        return int(recorded[0])
    return recorded


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_single_env_replays_the_rust_trajectory(env_id, trajectories):
    recording = trajectories[env_id.removeprefix("dojo/")]
    ref = recording["single"]
    env = gymnasium.make(env_id, **limit_of(recording))
    seed = ref["seed"]
    steps = 0
    for episode in ref["episodes"]:
        # The first reset is seeded, later ones continue the generator, as in the Rust run.
        obs, _ = env.reset(seed=seed)
        seed = None
        assert same_bits(flat(obs), f32(episode["reset_obs"]))
        for s in episode["steps"]:
            obs, reward, terminated, truncated, _ = env.step(action(env, f32(s["a"])))
            assert same_bits(flat(obs), f32(s["o"])), f"{env_id} step {steps}"
            assert same_bits(np.float64(reward), f64([s["r"]])[0]), f"{env_id} step {steps}"
            assert (terminated, truncated) == (s["term"], s["trunc"]), f"{env_id} step {steps}"
            steps += 1
    assert steps == 300
    # The recording spans several episodes ending both ways, or the test would prove less.
    assert len(ref["episodes"]) >= 2


def test_recordings_cover_termination_and_truncation(trajectories):
    ends = {"term": 0, "trunc": 0}
    for env in trajectories.values():
        for episode in env["single"]["episodes"]:
            for s in episode["steps"]:
                ends["term"] += s["term"]
                ends["trunc"] += s["trunc"]
    assert ends["term"] > 0 and ends["trunc"] > 0


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_vector_env_replays_the_rust_trajectory(env_id, trajectories):
    recording = trajectories[env_id.removeprefix("dojo/")]
    ref = recording["vector"]
    n = ref["num_envs"]
    venv = dojo_envs.make_vec(env_id, n, **limit_of(recording))
    obs, _ = venv.reset(seed=ref["seed"])
    width = len(ref["reset_obs"]) // n

    def rows(o):
        if isinstance(o, dict):
            return np.concatenate([o["observation"], o["achieved_goal"], o["desired_goal"]], 1)
        return o

    assert same_bits(rows(obs).ravel(), f32(ref["reset_obs"]))
    ended = 0
    for t, s in enumerate(ref["steps"]):
        actions = f32(s["a"]).reshape(n, -1)
        if isinstance(venv.single_action_space, gymnasium.spaces.Discrete):
            actions = actions[:, 0].astype(np.int64)
        obs, rewards, terminated, truncated, infos = venv.step(actions)
        assert same_bits(rows(obs).ravel(), f32(s["o"])), f"{env_id} step {t}"
        assert same_bits(rewards, f64(s["r"])), f"{env_id} step {t}"
        np.testing.assert_array_equal(terminated, s["term"])
        np.testing.assert_array_equal(truncated, s["trunc"])
        done = np.logical_or(s["term"], s["trunc"])
        if done.any():
            ended += int(done.sum())
            np.testing.assert_array_equal(infos["_final_obs"], done)
            expected = f32(s["final_o"]).reshape(n, width)
            for i in np.flatnonzero(done):
                final = flat(infos["final_obs"][i])
                assert same_bits(final, expected[i]), f"{env_id} step {t} copy {i}"
        else:
            assert "final_obs" not in infos
    assert ended > 0
