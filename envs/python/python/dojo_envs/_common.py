"""Pieces the single and vectorised environments share: spaces, seeds, render mode."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

#: Gymnasium-Robotics' keys of a goal environment's observation dict.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


class RenderModeNotAvailable(ValueError, TypeError):
    """A render mode other than ``None``: dojo-envs does not draw frames yet.

    Also a ``TypeError``, which is how an environment that takes no render mode fails, so
    that callers that try ``render_mode="rgb_array"`` first and fall back on ``TypeError``
    (Stable-Baselines3's ``make_vec_env``) get a working environment.
    """


def check_render_mode(render_mode: str | None) -> None:
    """Accepts only ``None``: dojo-envs does not draw frames yet (another issue)."""
    if render_mode is not None:
        raise RenderModeNotAvailable(
            f"render_mode={render_mode!r} is not available yet: dojo-envs does not render "
            "frames so far; only render_mode=None is accepted"
        )


def check_seed(seed: Any) -> int | None:
    """A seed as the Rust side takes it: ``None`` or an integer in [0, 2**64)."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    if not 0 <= int(seed) < 2**64:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return int(seed)


def box(low: np.ndarray, high: np.ndarray) -> spaces.Box:
    """A float32 Box with the Rust bounds."""
    return spaces.Box(low=low, high=high, dtype=np.float32)


def observation_space(spec: dict[str, Any]) -> spaces.Space:
    """The Box of a flat environment, or Gymnasium-Robotics' Dict for a goal environment."""
    low, high = spec["observation_low"], spec["observation_high"]
    goal = spec["goal"]
    if goal is None:
        return box(low, high)
    return spaces.Dict(
        {key: box(low[slice(*goal[key])], high[slice(*goal[key])]) for key in GOAL_KEYS}
    )


def goal_views(flat: np.ndarray, goal: dict[str, Any]) -> dict[str, np.ndarray]:
    """Views (no copies) of the observation dict's parts in a flat observation array."""
    return {key: flat[..., slice(*goal[key])] for key in GOAL_KEYS}


def time_limit_max(dojo_id: str, params: list[dict[str, Any]]) -> int:
    """The largest ``max_episode_steps`` the Rust env takes: its limit under Gymnasium's."""
    for p in params:
        if p["name"] == "max_episode_steps":
            return int(p["max"])
    raise ValueError(f"{dojo_id} declares no max_episode_steps parameter")


def rewards_for(
    core: Any, goal: dict[str, Any], achieved_goal: Any, desired_goal: Any
) -> float | np.ndarray:
    """``compute_reward`` over any leading batch shape, by the Rust reward function."""
    achieved = np.asarray(achieved_goal, dtype=np.float32)
    desired = np.asarray(desired_goal, dtype=np.float32)
    if achieved.shape != desired.shape or achieved.ndim == 0:
        raise ValueError(
            f"achieved_goal {achieved.shape} and desired_goal {desired.shape} must have the "
            "same shape, goals along the last axis"
        )
    k = achieved.shape[-1]
    rewards = core.compute_reward(
        np.ascontiguousarray(achieved.reshape(-1, k)),
        np.ascontiguousarray(desired.reshape(-1, k)),
    )
    if achieved.ndim == 1:
        return float(rewards[0])
    return rewards.reshape(achieved.shape[:-1])
