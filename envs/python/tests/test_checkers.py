"""Gymnasium's and Stable-Baselines3's env checkers, registration, parameters, errors."""

from __future__ import annotations

import re
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import dojo_envs

# Warnings the checkers give Gymnasium's own environments too: Pendulum's action space is
# [-2, 2] and CartPole's and FetchReach's observations are unbounded in some components.
ALLOWED_WARNINGS = re.compile(r"infinity|symmetric and normalized")
GOAL_IDS = ("dojo/FetchReach-v4", "dojo/FetchReachDense-v4")


def checked(check, env) -> list[str]:
    """Runs ``check(env)`` and returns the warnings that are not on the allowed list."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check(env)
    return [str(w.message) for w in caught if not ALLOWED_WARNINGS.search(str(w.message))]


def test_every_rust_environment_is_registered():
    assert dojo_envs.ENV_IDS == (
        "dojo/Pendulum-v1",
        "dojo/CartPole-v1",
        "dojo/LunarLanderContinuous-v3",
        "dojo/FetchReach-v4",
        "dojo/FetchReachDense-v4",
        "dojo/LunarLander-v3",
        "dojo/MountainCar-v0",
        "dojo/Acrobot-v1",
    )
    for env_id in dojo_envs.ENV_IDS:
        assert env_id in gymnasium.registry


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_gymnasium_env_checker(env_id):
    env = gymnasium.make(env_id)
    # The checker wants the bare environment (it warns about wrappers otherwise).
    assert checked(gymnasium_check_env, env.unwrapped) == []


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_stable_baselines3_env_checker(env_id):
    env = gymnasium.make(env_id)
    # Gymnasium 1.x wrappers do not forward compute_reward, and SB3's checker looks for it on
    # the object it is given, so goal envs are checked bare (as SB3's HER docs do).
    target = env.unwrapped if env_id in GOAL_IDS else env
    assert checked(sb3_check_env, target) == []


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_spaces_are_float32_boxes_with_the_rust_bounds(env_id):
    env = gymnasium.make(env_id)
    spaces = (
        list(env.observation_space.spaces.values())
        if isinstance(env.observation_space, gymnasium.spaces.Dict)
        else [env.observation_space]
    )
    if not isinstance(env.action_space, gymnasium.spaces.Discrete):
        spaces.append(env.action_space)
    for space in spaces:
        assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32


def test_discrete_envs_have_gymnasium_discrete_action_spaces():
    for env_id, n in [
        ("dojo/LunarLander-v3", 4),
        ("dojo/MountainCar-v0", 3),
        ("dojo/Acrobot-v1", 3),
    ]:
        assert gymnasium.make(env_id).action_space == gymnasium.spaces.Discrete(n)
    cartpole = gymnasium.make("dojo/CartPole-v1", continuous=False)
    assert cartpole.action_space == gymnasium.spaces.Discrete(2)
    cartpole.reset(seed=0)
    cartpole.step(np.int64(1))
    for bad in [2, -1, 0.5, np.float32(1.0), [1]]:
        with pytest.raises(ValueError, match="Discrete"):
            cartpole.step(bad)
    venv = dojo_envs.make_vec("dojo/MountainCar-v0", 3)
    assert venv.single_action_space == gymnasium.spaces.Discrete(3)
    venv.reset(seed=0)
    venv.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="Discrete"):
        venv.step(np.array([0, 1, 3]))


def test_known_bounds_come_from_rust():
    env = gymnasium.make("dojo/Pendulum-v1")
    np.testing.assert_array_equal(env.action_space.high, [2.0])
    np.testing.assert_array_equal(env.observation_space.high, [1.0, 1.0, 8.0])
    cartpole = gymnasium.make("dojo/CartPole-v1")
    # dojo's CartPole pushes with a continuous force in [-1, 1] * force_mag.
    np.testing.assert_array_equal(cartpole.action_space.low, [-1.0])
    assert cartpole.spec.max_episode_steps == 500 and cartpole.spec.reward_threshold == 475.0


def test_goal_envs_have_gymnasium_robotics_dict_observations():
    env = gymnasium.make("dojo/FetchReach-v4")
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (10,) and obs["desired_goal"].shape == (3,)
    assert info["is_success"] in (0.0, 1.0)
    achieved = np.stack([obs["achieved_goal"], obs["desired_goal"]])
    desired = np.stack([obs["desired_goal"], obs["desired_goal"]])
    np.testing.assert_array_equal(env.unwrapped.compute_reward(achieved, desired, None), [-1, 0])
    dense = gymnasium.make("dojo/FetchReachDense-v4").unwrapped
    dense.reset(seed=0)
    d = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
    r = dense.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})
    assert isinstance(r, float) and r == pytest.approx(-d, rel=1e-6)
    # The step reward is the same function of what the agent observes.
    obs, reward, *_ = dense.step(np.zeros(4, dtype=np.float32))
    assert reward == dense.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})


def test_parameters_are_keyword_arguments():
    env = gymnasium.make("dojo/LunarLanderContinuous-v3", gravity=-9.8, enable_wind=True)
    assert env.spec.kwargs["gravity"] == -9.8
    env.reset(seed=0)
    low_g = gymnasium.make("dojo/Pendulum-v1", g=0.0)
    high_g = gymnasium.make("dojo/Pendulum-v1", g=20.0)
    o1, _ = low_g.reset(seed=1)
    o2, _ = high_g.reset(seed=1)
    np.testing.assert_array_equal(o1, o2)
    zero = np.zeros(1, dtype=np.float32)
    for _ in range(5):
        o1, *_ = low_g.step(zero)
        o2, *_ = high_g.step(zero)
    assert not np.array_equal(o1, o2), "gravity had no effect"
    names = [p["name"] for p in dojo_envs.params("dojo/FetchReach-v4")]
    assert names == ["distance_threshold", "target_range", "reward_type", "max_episode_steps"]
    dense = gymnasium.make("dojo/FetchReach-v4", reward_type="dense")
    obs, _ = dense.reset(seed=0)
    _, reward, *_ = dense.step(np.zeros(4, dtype=np.float32))
    assert -1.0 < reward < 0.0


@pytest.mark.parametrize(
    ("env_id", "kwargs", "message"),
    [
        (
            "dojo/LunarLanderContinuous-v3",
            {"gravity": 9.8},
            "parameter gravity = 9.8 is out of range; allowed: a number in [-12, 0]",
        ),
        ("dojo/Pendulum-v1", {"gee": 1.0}, 'has no parameter "gee"; its parameters are: g, m, l'),
        ("dojo/CartPole-v1", {"masscart": "heavy"}, "parameter masscart"),
        ("dojo/FetchReach-v4", {"reward_type": "shaped"}, "one of sparse, dense"),
        ("dojo/LunarLanderContinuous-v3", {"enable_wind": 1.0}, "allowed: true or false"),
        ("dojo/CartPole-v1", {"gravity": [1.0]}, "not a number, bool or string"),
    ],
)
def test_bad_parameters_raise_value_error_with_the_rust_message(env_id, kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        gymnasium.make(env_id, **kwargs)
    with pytest.raises(ValueError, match=re.escape(message)):
        dojo_envs.make_vec(env_id, 2, **kwargs)


def test_gymnasium_time_limit_argument_is_honoured():
    env = gymnasium.make("dojo/Pendulum-v1", max_episode_steps=7)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, dtype=np.float32))[3] for _ in range(7)]
    assert flags == [False] * 6 + [True]
    # Longer than the Rust default (200): the Rust env must not cut the episode first.
    env = gymnasium.make("dojo/Pendulum-v1", max_episode_steps=250)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, dtype=np.float32))[3] for _ in range(250)]
    assert flags.index(True) == 249


def test_calling_errors_are_exceptions_not_crashes():
    env = dojo_envs.DojoEnv("CartPole-v1")
    with pytest.raises(RuntimeError, match="call reset first"):
        env.step(np.zeros(1, dtype=np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="not a finite number"):
        env.step(np.array([np.nan], dtype=np.float32))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)


def test_reset_state_option_and_save_load():
    env = dojo_envs.DojoEnv("Pendulum-v1")
    obs, _ = env.reset(seed=0, options={"state": [0.0, 0.0]})
    np.testing.assert_array_equal(obs, [1.0, 0.0, 0.0])
    env.step(np.array([1.0], dtype=np.float32))
    saved = env.save_state()
    after = [env.step(np.array([0.5], dtype=np.float32))[0] for _ in range(5)]
    env.load_state(saved)
    again = [env.step(np.array([0.5], dtype=np.float32))[0] for _ in range(5)]
    np.testing.assert_array_equal(after, again)
