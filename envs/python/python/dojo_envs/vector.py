"""The vectorised environment: a ``gymnasium.vector.VectorEnv`` over one Rust ``VecEnv``.

Autoreset: ``AutoresetMode.SAME_STEP``, because that is what the Rust ``VecEnv`` does (and
Stable-Baselines3's convention). A copy whose episode ends in a step is reset in that same
step: its row of the returned observations is the first observation of the next episode, its
reward and terminated/truncated flags are those of the step that ended the episode, and
``infos["final_obs"]`` (masked by ``infos["_final_obs"]``) holds the observation the episode
ended on, with ``infos["final_info"]`` likewise. This is the layout Gymnasium's
``SyncVectorEnv(..., autoreset_mode=AutoresetMode.SAME_STEP)`` produces: ``final_obs`` is an
object array with copy ``i``'s last observation (an array, or a dict for goal envs) where it
ended and ``None`` elsewhere. When an episode ends,
``infos["episode"] = {"r": return, "l": length}`` (masked by ``infos["_episode"]``) as well.

Buffers: ``reset`` and ``step`` return the *same* numpy arrays every call (observations,
rewards, terminations, truncations and the arrays in ``infos``), overwritten in place by the
next ``reset``/``step``; nothing is allocated for them per step. Callers that keep results past
the next call must copy them (``np.copy``), and must not read or write them from another thread
while a step runs.

Rendering: with ``render_mode="rgb_array"``, ``render()`` returns a tuple of ``num_envs`` new
``uint8`` arrays ``(height, width, 3)``, copy ``i``'s current state at index ``i``, as
Gymnasium's ``SyncVectorEnv`` returns its sub-environments' frames; all are drawn in one call
with the GIL released. A copy whose episode just ended shows its next episode's first state
(same-step autoreset).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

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
)


class DojoVectorEnv(VectorEnv):
    """``num_envs`` copies of one dojo environment, stepped together in Rust (GIL released)."""

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": list(RENDER_MODES),
    }

    def __init__(
        self,
        dojo_id: str,
        num_envs: int,
        render_mode: str | None = None,
        render_width: int | None = None,
        **params: Any,
    ) -> None:
        """Makes ``num_envs`` copies of Rust environment ``dojo_id`` with its parameters.

        ``render_mode`` and ``render_width`` are as for ``DojoEnv``.
        """
        check_render_mode(render_mode)
        width = pick_render_width(dojo_id, render_width)
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self._core = _core.VecEnv(dojo_id, int(num_envs), **params)
        spec = self._core.spec()
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self._render_width = width
        if render_mode is not None:
            self._core.render_size(width)  # a ValueError naming render_width, now, not later
        self.metadata = {
            **type(self).metadata,
            "render_modes": list(RENDER_MODES),
            "render_fps": render_fps(self._core.frame_dt()),
        }
        self.single_observation_space = observation_space(spec)
        self.single_action_space = action_space(spec)
        self._discrete = spec["action_n"]
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._goal = spec["goal"]

        b = self._core.buffers()
        self._actions = b["actions"]
        self._rewards = b["rewards"]
        self._terminated = b["terminated"]
        self._truncated = b["truncated"]
        self._done = done = b["done"]
        final_info: dict[str, Any] = {}
        self._step_info: dict[str, Any] = {}
        self._reset_info: dict[str, Any] = {}
        final = b["final_observations"]
        # final_obs as SyncVectorEnv has it: row views made once, put in place per ended step.
        self._final_rows = np.empty(self.num_envs, dtype=object)
        self._final_obs = np.full(self.num_envs, None, dtype=object)
        if self._goal is None:
            self._observations: Any = b["observations"]
            for i in range(self.num_envs):
                self._final_rows[i] = final[i]
        else:
            self._observations = goal_views(b["observations"], self._goal)
            for i in range(self.num_envs):
                self._final_rows[i] = goal_views(final[i], self._goal)
            all_true = np.ones(self.num_envs, dtype=bool)
            success = {"is_success": b["is_success"], "_is_success": all_true}
            self._step_info.update(success)
            self._reset_info.update(success)
            final_info.update({"is_success": b["final_is_success"], "_is_success": done})
        # The layout Gymnasium's SyncVectorEnv gives in SAME_STEP mode (see the module doc).
        self._done_info = {
            "final_obs": self._final_obs,
            "_final_obs": done,
            "final_info": final_info,
            "_final_info": done,
            "episode": {"r": b["episode_returns"], "l": b["episode_lengths"]},
            "_episode": done,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Resets every copy; with ``seed``, copy ``i`` is seeded with ``seed + i``."""
        if isinstance(seed, (list, tuple)):
            raise ValueError("dojo seeds copy i with seed + i; pass one integer seed, not a list")
        if options:
            raise ValueError(f"dojo's vectorised reset takes no options, got {sorted(options)}")
        seed = check_seed(seed)
        super().reset(seed=seed)
        self._core.reset(seed)
        return self._observations, dict(self._reset_info)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every copy with its row of ``actions``.

        ``actions`` is ``[num_envs, act_dim]`` floats, or for a discrete space ``[num_envs]``
        integers.
        """
        if self._discrete is not None:
            indices = discrete_actions(actions, (self.num_envs,), self._discrete)
            np.copyto(self._actions[:, 0], indices, casting="unsafe")
        elif np.shape(actions) != self._actions.shape:
            raise ValueError(
                f"actions have shape {np.shape(actions)}; expected {self._actions.shape}"
            )
        else:
            np.copyto(self._actions, actions, casting="same_kind")
        infos = dict(self._step_info)
        if self._core.step():
            # In place (no allocation): the ended copies' rows, None for the others.
            self._final_obs.fill(None)
            np.copyto(self._final_obs, self._final_rows, where=self._done)
            infos.update(self._done_info)
        return self._observations, self._rewards, self._terminated, self._truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every copy's current state as new ``uint8`` RGB arrays ``(height, width, 3)``.

        With ``render_mode=None`` it warns and returns ``None``, as the single env does.
        """
        if self.render_mode is None:
            gymnasium.logger.warn(
                "You are calling render method without specifying any render mode; "
                'pass render_mode="rgb_array" to make_vec'
            )
            return None
        return self._core.render(self._render_width)

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> float | np.ndarray:
        """The goal environment's reward for goal pairs, batched over leading axes."""
        if self._goal is None:
            raise ValueError("compute_reward: not a goal environment")
        return rewards_for(self._core, self._goal, achieved_goal, desired_goal)

    def save_state(self) -> bytes:
        """The state of every copy; ``load_state`` of it makes later steps bit-identical."""
        return self._core.save_state()

    def load_state(self, state: bytes) -> None:
        """Restores a ``save_state`` of an identically made vectorised environment."""
        self._core.load_state(state)


def make_vec(env_id: str, num_envs: int, **params: Any) -> DojoVectorEnv:
    """``num_envs`` copies of ``env_id`` (``dojo/`` prefix optional) with Rust parameters.

    The Rust ``max_episode_steps`` parameter is the time limit here (no TimeLimit wrapper).
    """
    return DojoVectorEnv(env_id.removeprefix("dojo/"), num_envs, **params)


def vector_entry_point(
    num_envs: int, dojo_id: str, gymnasium_time_limit: bool = True, **params: Any
) -> DojoVectorEnv:
    """``gymnasium.make_vec``'s entry point; Gymnasium passes the time limit as a parameter."""
    del gymnasium_time_limit  # the vectorised env always applies the Rust limit
    return DojoVectorEnv(dojo_id, num_envs, **params)
