"""Registration of every stagegym environment with Gymnasium.

The env classes are the entry points of the ``stagegym.envs`` group (stagegym's own pyproject declares
the built-ins; another package can add its tasks the same way), each named by its task; ids are
``stagegym/<name>-v0``. Each class's ``task`` (a TaskSpec) is the one source of its stages and time limit.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from stagegym import plugins


def env_ids() -> list[str]:
    return [f"stagegym/{name}-v0" for name in plugins.available("envs")]


def resolve_env_id(name: str) -> str:
    """The full id for ``stagegym/Tetris-v0``, ``Tetris-v0`` or ``Tetris``; ValueError listing the known ids otherwise."""
    ids = env_ids()
    if name in ids:
        return name
    for full in ids:
        short = full.split("/", 1)[1]
        if name in (short, short.removesuffix("-v0")):
            return full
    raise ValueError(f"unknown env {name!r}; known: {', '.join(ids)} (short names like 'PushBall' work too; see `stagegym envs`).")


def proprio_dim(env_id: str) -> int | None:
    """How many leading terms of ``env_id``'s state observation describe the robot itself (joints,
    gripper, tool), from its class (``proprio_dim``); None where the env does not say."""
    cls = _env_class(env_id)
    value = getattr(cls, "proprio_dim", None) if cls is not None else None
    return int(value) if isinstance(value, (int, np.integer)) and value > 0 else None


def grip_terms(env_id: str) -> tuple[int, ...] | None:
    """The state terms of ``env_id`` that describe its gripper (``grip_terms`` of its class: on the ABB tasks
    the jaw opening and the jaw target relative to it), or None where the env does not say."""
    cls = _env_class(env_id)
    value = getattr(cls, "grip_terms", None) if cls is not None else None
    if not value or not all(isinstance(v, (int, np.integer)) and v >= 0 for v in value):
        return None
    return tuple(int(v) for v in value)


def state_dim(env_id: str) -> int | None:
    """The length of ``env_id``'s state observation, from its class (``proprio_dim + task_obs_dim``), without
    making the env; None where the class does not say. A dataset recorded with another layout (an older
    release's) has states of another width: :func:`stagegym.data.check_state_layout` refuses it."""
    cls = _env_class(env_id)
    terms = [getattr(cls, name, None) for name in ("proprio_dim", "task_obs_dim")] if cls is not None else [None]
    if not all(isinstance(v, (int, np.integer)) and v >= 0 for v in terms):
        return None
    return int(sum(terms)) or None


def _env_class(env_id: str) -> Any:
    try:
        spec = gym.spec(env_id)
    except gym.error.Error:
        return None
    entry = spec.entry_point
    try:
        return gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    except (ImportError, AttributeError, ValueError):
        return None


def default_camera(env_id: str) -> str | None:
    """The observation camera ``gym.make(env_id)`` uses when none is given (its task's first camera),
    or None for an id that is not registered here or not a stagegym task. Nothing is imported that
    the Gymnasium registry does not already name."""
    cls = _env_class(env_id)
    task = getattr(cls, "task", None)
    cameras = getattr(task, "cameras", None)
    return str(cameras[0]) if cameras else None


def register_env(env_class: type, name: str | None = None) -> str:
    """Register a StageEnv class as ``stagegym/<name>-v0`` (default: its task's name); returns the id.

    The id also gets the batched vector env as its ``vector_entry_point``:
    ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``."""
    env_id = f"stagegym/{name or env_class.task.name}-v0"
    if env_id not in gym.registry:
        from stagegym.envs.vector import vector_entry_point  # the batched vector env, same class

        entry_point = f"{env_class.__module__}:{env_class.__qualname__}"
        gym.register(
            id=env_id,
            entry_point=entry_point,
            vector_entry_point=vector_entry_point(entry_point),
            max_episode_steps=env_class.task.max_episode_steps,
        )
    return env_id


def register_all() -> None:
    for name in plugins.available("envs"):
        env_id = f"stagegym/{name}-v0"
        if env_id not in gym.registry:
            register_env(plugins.load("envs", name), name)
