"""The single environment: a ``gymnasium.Env`` over one Rust ``dojo_envs::Env``."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from dojo_envs import _core
from dojo_envs._common import (
    RENDER_MODES,
    action_space,
    check_render_mode,
    check_seed,
    discrete_actions,
    goal_views,
    observation_space,
    pick_render_width,
    render_fps,
    rewards_for,
    time_limit_max,
)

_PARAMS = {e["id"]: e["params"] for e in _core.registry()}


class DojoEnv(gymnasium.Env):
    """A dojo environment; observations float32 with the Rust bounds, rewards Python floats.

    ``reset`` options: ``{"state": [...]}`` starts from an explicit physical state (Pendulum
    and CartPole; see the Rust ``ResetOptions``).

    Rendering: with ``render_mode="rgb_array"``, ``render()`` draws the current state (the
    Rust ``Env::frame``, rasterised by ``dojo_envs::render::raster``, the server's GIF
    rasteriser) into a new ``uint8`` array of shape ``(height, width, 3)``, the GIL released
    while drawing. ``render_width`` sets the width in pixels (16 to 800; default Gymnasium's:
    500 for Pendulum, 600 for the others); the height follows the environment's view.
    ``metadata["render_fps"]`` is real time, one frame per step of the simulation's ``dt``.
    Nothing is drawn unless ``render()`` is called.
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES)}

    def __init__(
        self,
        dojo_id: str,
        render_mode: str | None = None,
        gymnasium_time_limit: bool = False,
        render_width: int | None = None,
        **params: Any,
    ) -> None:
        """Makes Rust environment ``dojo_id`` (no ``dojo/`` prefix) with its parameters.

        With ``gymnasium_time_limit`` (how ``gymnasium.make`` builds it) Gymnasium's
        ``TimeLimit`` truncates episodes, so the Rust limit is set to its maximum; otherwise
        the Rust ``max_episode_steps`` parameter (default from the registry) does.
        ``render_mode`` is ``None`` or ``"rgb_array"``; ``render_width`` (pixels) is the image
        width for the latter.
        """
        check_render_mode(render_mode)
        width = pick_render_width(dojo_id, render_width)
        if gymnasium_time_limit:
            if "max_episode_steps" in params:
                raise ValueError(
                    "max_episode_steps is applied by Gymnasium's TimeLimit here; pass it to "
                    "gymnasium.make as its own argument"
                )
            params["max_episode_steps"] = time_limit_max(dojo_id, _PARAMS.get(dojo_id, []))
        self._core = _core.Env(dojo_id, **params)
        self._spec = self._core.spec()
        self._action = self._core.action
        self.render_mode = render_mode
        self._render_width = width
        if render_mode is not None:
            self._core.render_size(width)  # a ValueError naming render_width, now, not later
        # Per instance: the frame rate is each environment's own (the class has the modes).
        self.metadata = {
            "render_modes": list(RENDER_MODES),
            "render_fps": render_fps(self._core.frame_dt()),
        }
        self.observation_space = observation_space(self._spec)
        self.action_space = action_space(self._spec)
        self._discrete = self._spec["action_n"]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Starts an episode; ``seed`` reseeds the Rust generator, ``None`` continues it."""
        seed = check_seed(seed)  # before Gymnasium's check, for the message naming the range
        super().reset(seed=seed)
        options = dict(options or {})
        state = options.pop("state", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; dojo takes only 'state'")
        if state is not None:
            state = [float(x) for x in np.asarray(state, dtype=np.float64).ravel()]
        obs = self._core.reset(seed, state)
        return self._observation(obs), self._info()

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Applies ``action``.

        A box action is clipped into the space by the Rust env; a discrete one must be an
        integer in ``[0, n)``.
        """
        if self._discrete is not None:
            self._action[0] = discrete_actions(action, (), self._discrete)
            obs, reward, terminated, truncated = self._core.step()
            return self._observation(obs), reward, terminated, truncated, self._info()
        if np.shape(action) != self._action.shape:
            raise ValueError(
                f"action has shape {np.shape(action)}; the action space has {self._action.shape}"
            )
        np.copyto(self._action, action, casting="same_kind")
        obs, reward, terminated, truncated = self._core.step()
        return self._observation(obs), reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        """The current state as a new ``uint8`` RGB array ``(height, width, 3)``.

        Before the first reset it shows the environment's initial pose. With
        ``render_mode=None`` it warns, as Gymnasium's environments do, and returns ``None``.
        """
        if self.render_mode is None:
            name = self.spec.id if self.spec is not None else self._spec["id"]
            gymnasium.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gymnasium.make("{name}", render_mode="rgb_array")'
            )
            return None
        return self._core.render(self._render_width)

    def save_state(self) -> bytes:
        """The complete Rust state; ``load_state`` of it makes later steps bit-identical."""
        return self._core.save_state()

    def load_state(self, state: bytes) -> None:
        """Restores a ``save_state`` of an environment made with the same id and parameters."""
        self._core.load_state(state)

    def _observation(self, obs: np.ndarray) -> Any:
        """The observation as the observation space has it (flat here)."""
        return obs

    def _info(self) -> dict[str, Any]:
        """The step info (none for flat environments)."""
        return {}


class DojoGoalEnv(DojoEnv):
    """A goal environment as Gymnasium-Robotics has it: Dict observations, ``compute_reward``.

    The observation dict's arrays are views into one fresh float32 array per step; ``info``
    carries ``is_success`` (1.0 or 0.0).
    """

    def __init__(self, dojo_id: str, render_mode: str | None = None, **kwargs: Any) -> None:
        """Makes goal environment ``dojo_id``; see ``DojoEnv``."""
        super().__init__(dojo_id, render_mode=render_mode, **kwargs)
        self._goal = self._spec["goal"]

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> float | np.ndarray:
        """The reward ``step`` would give, for one goal pair or batches (``info`` unused)."""
        return rewards_for(self._core, self._goal, achieved_goal, desired_goal)

    def _observation(self, obs: np.ndarray) -> Any:
        """The observation dict (observation, achieved_goal, desired_goal)."""
        return goal_views(obs, self._goal)

    def _info(self) -> dict[str, Any]:
        """Gymnasium-Robotics' ``is_success``."""
        return {"is_success": float(self._core.is_success())}
