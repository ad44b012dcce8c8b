"""Pieces the single and vectorised environments share: spaces, seeds, rendering."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

#: Gymnasium-Robotics' keys of a goal environment's observation dict.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")

#: The render modes dojo environments draw: Gymnasium's ``rgb_array`` (a ``uint8`` array of
#: shape ``(height, width, 3)``). ``gymnasium.make`` adds ``rgb_array_list`` (its
#: ``RenderCollection``) and ``human`` (its ``HumanRendering``, which needs pygame) on top.
RENDER_MODES = ("rgb_array",)

#: Image widths by default (pixels), Gymnasium's sizes for its own versions of these
#: environments: Pendulum 500x500, CartPole and LunarLander 600x400. The height follows the
#: environment's view (FetchReach's side and top views: 600x272).
DEFAULT_RENDER_WIDTH = 600
_RENDER_WIDTHS = {"Pendulum-v1": 500, "Acrobot-v1": 500}


class RenderModeNotAvailable(ValueError, TypeError):
    """A render mode other than ``None`` and ``"rgb_array"``.

    Also a ``TypeError``, which is how an environment that takes no render mode fails, so that
    callers that try a render mode first and fall back on ``TypeError`` (as Stable-Baselines3's
    ``make_vec_env`` does with ``rgb_array``) still get a working environment.
    """


def check_render_mode(render_mode: str | None) -> None:
    """Accepts ``None`` and the modes in ``RENDER_MODES``; raises naming them otherwise."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        supported = ", ".join(repr(m) for m in RENDER_MODES)
        raise RenderModeNotAvailable(
            f"render_mode={render_mode!r} is not supported: dojo environments render "
            f"{supported} (or nothing, with render_mode=None)"
        )


def pick_render_width(dojo_id: str, width: Any) -> int:
    """The image width to draw ``dojo_id`` at: ``width``, or the default when it is ``None``.

    Only the type is checked here; the range (and the height it gives) is checked by the Rust
    rasteriser when the environment is made with ``render_mode="rgb_array"``.
    """
    if width is None:
        return _RENDER_WIDTHS.get(dojo_id, DEFAULT_RENDER_WIDTH)
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or width < 1:
        raise ValueError(f"render_width must be a positive integer (pixels), got {width!r}")
    return int(width)


def render_fps(dt: float) -> int | float:
    """Gymnasium's ``metadata["render_fps"]`` for steps of ``dt`` seconds: real time."""
    fps = 1.0 / dt
    return round(fps) if abs(fps - round(fps)) < 1e-3 else fps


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


def action_space(spec: dict[str, Any]) -> spaces.Space:
    """Gymnasium's Discrete(n) for a discrete dojo space, else the float32 Box."""
    if spec["action_n"] is not None:
        return spaces.Discrete(spec["action_n"])
    return box(spec["action_low"], spec["action_high"])


def discrete_actions(actions: Any, shape: tuple[int, ...], n: int) -> np.ndarray:
    """``actions`` as integers of ``shape`` (``()`` for one), checked as Discrete takes them.

    Gymnasium's Discrete holds whole numbers of an integer type in ``[0, n)``.
    """
    a = np.asarray(actions)
    if a.shape != shape:
        raise ValueError(f"action has shape {a.shape}; Discrete({n}) actions have {shape}")
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"action {actions!r} is not an integer; the action space is Discrete({n})")
    if ((a < 0) | (a >= n)).any():
        raise ValueError(f"action {actions!r} is not one of 0 to {n - 1} of Discrete({n})")
    return a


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
