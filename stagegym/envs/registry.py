"""Registration of every stagegym environment with Gymnasium."""

from __future__ import annotations

from importlib import import_module

import gymnasium as gym

#: env class entry points, by task name; ids are ``stagegym/<name>-v0``. Each class's ``task``
#: (a TaskSpec) is the one source of its stages and time limit.
ENTRY_POINTS: dict[str, str] = {
    "Tetris": "stagegym.envs.abb.tetris:TetrisEnv",
    "KitAssembly": "stagegym.envs.abb.kit_assembly:KitAssemblyEnv",
    "PushBall": "stagegym.envs.abb.push_ball:PushBallEnv",
}


def env_ids() -> list[str]:
    return [f"stagegym/{name}-v0" for name in ENTRY_POINTS]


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


def _env_class(entry: str) -> type:
    module, attr = entry.split(":")
    return getattr(import_module(module), attr)


def register_all() -> None:
    for name, entry in ENTRY_POINTS.items():
        env_id = f"stagegym/{name}-v0"
        if env_id in gym.registry:
            continue
        limit = _env_class(entry).task.max_episode_steps
        gym.register(id=env_id, entry_point=entry, max_episode_steps=limit)
