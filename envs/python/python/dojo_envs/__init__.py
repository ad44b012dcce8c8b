"""dojo's environments (the Rust crate dojo-envs) as Gymnasium environments.

Importing this package registers every dojo environment with Gymnasium under the ``dojo/``
namespace, so ``gymnasium.make("dojo/LunarLanderContinuous-v3", gravity=-9.8)`` works; the
keyword arguments are the Rust registry's parameters (``dojo_envs.params(id)`` lists them) and
a bad one raises ``ValueError`` with the Rust message naming the parameter and its range.

``dojo_envs.make_vec(id, num_envs, **params)`` gives the vectorised form, a
``gymnasium.vector.VectorEnv`` stepping all copies in Rust with the GIL released.
"""

from __future__ import annotations

from typing import Any

import gymnasium

from dojo_envs import _core
from dojo_envs._common import RenderModeNotAvailable
from dojo_envs.env import DojoEnv, DojoGoalEnv
from dojo_envs.vector import DojoVectorEnv, make_vec

__all__ = [
    "ENV_IDS",
    "DojoEnv",
    "DojoGoalEnv",
    "DojoVectorEnv",
    "RenderModeNotAvailable",
    "make",
    "make_vec",
    "params",
]

_REGISTRY: dict[str, dict[str, Any]] = {e["id"]: e for e in _core.registry()}

#: Gymnasium ids registered by this package, e.g. ``dojo/Pendulum-v1``.
ENV_IDS: tuple[str, ...] = tuple(f"dojo/{i}" for i in _REGISTRY)


def params(env_id: str) -> list[dict[str, Any]]:
    """The parameters of ``env_id`` (with or without ``dojo/``): name, doc, kind, default, range."""
    return list(_REGISTRY[env_id.removeprefix("dojo/")]["params"])


def make(env_id: str, **kwargs: Any) -> gymnasium.Env:
    """``gymnasium.make`` for a dojo id, accepting it with or without the ``dojo/`` prefix."""
    name = env_id if env_id.startswith("dojo/") else f"dojo/{env_id}"
    return gymnasium.make(name, **kwargs)


def _register() -> None:
    """Registers every Rust environment with Gymnasium, time limit from the Rust default."""
    for dojo_id, info in _REGISTRY.items():
        cls = DojoGoalEnv if info["goal"] else DojoEnv
        gymnasium.register(
            id=f"dojo/{dojo_id}",
            entry_point=f"dojo_envs.env:{cls.__name__}",
            vector_entry_point="dojo_envs.vector:vector_entry_point",
            # Gymnasium's TimeLimit applies the limit (so gymnasium.make's own
            # max_episode_steps argument works); gymnasium_time_limit tells the env so.
            max_episode_steps=info["max_episode_steps"],
            reward_threshold=info["reward_threshold"],
            kwargs={"dojo_id": dojo_id, "gymnasium_time_limit": True},
        )


_register()
