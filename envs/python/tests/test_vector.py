"""The vectorised environment: Gymnasium's checks, same-step autoreset, no per-step allocation."""

from __future__ import annotations

import sys
import threading
import time
import tracemalloc

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv

import dojo_envs


def random_actions(venv, rng):
    """Actions drawn from 1.2 times a box, so clipping happens too; any of a discrete space's."""
    if isinstance(venv.single_action_space, gymnasium.spaces.Discrete):
        return rng.integers(0, venv.single_action_space.n, size=venv.num_envs)
    high = venv.single_action_space.high
    return (rng.uniform(-1.2, 1.2, size=venv.action_space.shape) * high).astype(np.float32)


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_vector_env_is_a_gymnasium_vector_env(env_id):
    venv = dojo_envs.make_vec(env_id, 3)
    assert isinstance(venv, VectorEnv) and venv.num_envs == 3
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    single = gymnasium.make(env_id)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    obs, info = venv.reset(seed=11)
    assert venv.observation_space.contains(obs)
    # Resets with the same seed give the same observations, as gymnasium's check_reset_seed asks.
    again, _ = dojo_envs.make_vec(env_id, 3).reset(seed=11)
    assert data_equivalence(obs, again, exact=True)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, rewards, terminated, truncated, infos = venv.step(random_actions(venv, rng))
        assert venv.observation_space.contains(obs)
        assert rewards.dtype == np.float64 and rewards.shape == (3,)
        assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
        assert isinstance(infos, dict)


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_same_step_autoreset_matches_gymnasium_sync_vector_env(env_id):
    """Bit for bit against SyncVectorEnv(SAME_STEP) over the single envs, infos included."""
    n = 4
    # Acrobot's 500-step limit outlasts the 260 steps here under random play.
    limit = {"max_episode_steps": 120} if env_id == "dojo/Acrobot-v1" else {}
    venv = dojo_envs.make_vec(env_id, n, **limit)
    sync = SyncVectorEnv(
        [lambda: gymnasium.make(env_id, **limit) for _ in range(n)],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    ours, _ = venv.reset(seed=5)
    theirs, _ = sync.reset(seed=5)
    assert data_equivalence(ours, theirs, exact=True)
    rng = np.random.default_rng(1)
    resets = 0
    for t in range(260):
        actions = random_actions(venv, rng)
        a = venv.step(actions)
        b = sync.step(actions)
        for mine, gyms in zip(a[:4], b[:4], strict=True):
            assert data_equivalence(mine, gyms, exact=True), f"{env_id} step {t}"
        info_a, info_b = a[4], b[4]
        # "episode" (return and length of the episode that ended) is dojo's addition.
        info_a = {k: v for k, v in info_a.items() if k not in ("episode", "_episode")}
        if "_final_obs" in info_b:
            resets += int(info_b["_final_obs"].sum())
            mask = info_b["_final_obs"]
            np.testing.assert_array_equal(info_a["_final_obs"], mask)
            assert data_equivalence(
                select(info_a["final_obs"], mask), select(info_b["final_obs"], mask), exact=True
            ), f"{env_id} step {t}"
            assert data_equivalence(
                select(info_a["final_info"], mask), select(info_b["final_info"], mask), exact=True
            )
        assert set(info_a) == set(info_b)
    assert resets > 0


def select(obs, mask):
    """Rows ``mask`` of a batched observation (array or dict of arrays)."""
    if isinstance(obs, dict):
        return {k: select(v, mask) for k, v in obs.items() if not k.startswith("_")}
    return list(obs[mask])


def test_episode_statistics_and_final_info_on_goal_envs():
    venv = dojo_envs.make_vec("dojo/FetchReachDense-v4", 2, max_episode_steps=5)
    venv.reset(seed=0)
    zero = np.zeros((2, 4), dtype=np.float32)
    total = np.zeros(2)
    for _ in range(5):
        obs, rewards, terminated, truncated, infos = venv.step(zero)
        total += rewards
        assert infos["is_success"].shape == (2,)
    assert truncated.all() and not terminated.any()
    np.testing.assert_array_equal(infos["episode"]["l"], [5, 5])
    np.testing.assert_allclose(infos["episode"]["r"], total, rtol=1e-12)
    assert set(infos["final_info"]) == {"is_success", "_is_success"}
    assert set(infos["final_obs"][0]) == {"observation", "achieved_goal", "desired_goal"}
    rewards = venv.compute_reward(obs["achieved_goal"], obs["desired_goal"], None)
    assert rewards.shape == (2,) and (rewards < 0).all()


def test_gymnasium_make_vec_uses_the_rust_vector_env():
    venv = gymnasium.make_vec("dojo/Pendulum-v1", num_envs=3)
    assert isinstance(venv.unwrapped, dojo_envs.DojoVectorEnv)
    venv.reset(seed=0)
    zero = np.zeros((3, 1), dtype=np.float32)
    for _ in range(199):
        assert not venv.step(zero)[3].any()
    assert venv.step(zero)[3].all(), "the registered time limit (200) applies"
    short = gymnasium.make_vec("dojo/Pendulum-v1", num_envs=2, max_episode_steps=3)
    short.reset(seed=0)
    assert [short.step(zero[:2])[3].all() for _ in range(3)] == [False, False, True]


def test_steps_return_the_same_arrays_and_allocate_nothing():
    venv = dojo_envs.make_vec("dojo/CartPole-v1", 64)
    obs0, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [random_actions(venv, rng) for _ in range(8)]
    first = venv.step(actions[0])
    kept = []
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for t in range(2000):
            out = venv.step(actions[t % 8])
            kept.append(out[:4])  # keeping them would keep any new arrays alive
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    for a, b in zip(first[:4], out[:4], strict=True):
        assert a is b
    assert out[0] is obs0
    # 2000 tuples of 4 references are about 200 kB; fresh arrays would add over 2.5 MB
    # (64 x 4 float32 observations, 64 float64 rewards and two bool arrays per step).
    assert after - before < 400_000, after - before


def test_step_releases_the_gil():
    """A Python thread runs while another thread is inside a vectorised step.

    With a switch interval of 0.5 s, a thread holding the GIL is not preempted within a step
    (tens of ms), so the ticker could not count during the step unless the step released it.
    The ticker may not be scheduled in time on a busy machine, hence a few tries; with the GIL
    held every try would count zero.
    """
    n = 1024
    venv = dojo_envs.make_vec("dojo/LunarLanderContinuous-v3", n)
    venv.reset(seed=0)
    actions = np.zeros((n, 2), dtype=np.float32)
    ticks = 0
    running = threading.Event()
    stop = threading.Event()

    def ticker():
        nonlocal ticks
        running.set()
        while not stop.is_set():
            ticks += 1

    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.5)
    thread = threading.Thread(target=ticker)
    thread.start()
    try:
        running.wait()
        tries = []
        venv.step(actions)  # fills the action buffer the core steps with below
        for _ in range(5):
            # The Rust step alone: numpy calls in the Python wrapper release the GIL themselves.
            before = ticks
            started = time.perf_counter()
            venv._core.step()
            tries.append((ticks - before, time.perf_counter() - started))
            if tries[-1][0] > 0:
                break
    finally:
        stop.set()
        thread.join()
        sys.setswitchinterval(interval)
    # (A try that counted takes about the switch interval: the ticker holds the GIL until
    # it must hand it back to the stepping thread.)
    assert tries[-1][0] > 0, tries


def test_bad_calls_are_errors():
    venv = dojo_envs.make_vec("dojo/CartPole-v1", 2)
    with pytest.raises(RuntimeError, match="call reset first"):
        venv.step(np.zeros((2, 1), dtype=np.float32))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 1), dtype=np.float32))
    with pytest.raises(ValueError, match="not a finite number"):
        venv.step(np.array([[0.0], [np.inf]], dtype=np.float32))
    with pytest.raises(ValueError, match="at least 1"):
        dojo_envs.make_vec("dojo/CartPole-v1", 0)
    with pytest.raises(ValueError, match="unknown environment"):
        dojo_envs.make_vec("dojo/Nope-v0", 2)
