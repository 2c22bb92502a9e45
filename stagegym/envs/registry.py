"""Registration of every stagegym environment with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

#: env class entry points, by task name; ids are ``stagegym/<name>-v0``
ENTRY_POINTS: dict[str, str] = {
    "Tetris": "stagegym.envs.abb.tetris:TetrisEnv",
    "KitAssembly": "stagegym.envs.abb.kit_assembly:KitAssemblyEnv",
    "PushBall": "stagegym.envs.abb.push_ball:PushBallEnv",
}

#: time limits (env steps) applied by gym.make, by task name
MAX_EPISODE_STEPS: dict[str, int] = {
    "Tetris": 200,
    "KitAssembly": 300,
    "PushBall": 200,
}


def env_ids() -> list[str]:
    return [f"stagegym/{name}-v0" for name in ENTRY_POINTS]


def register_all() -> None:
    for name, entry in ENTRY_POINTS.items():
        env_id = f"stagegym/{name}-v0"
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point=entry, max_episode_steps=MAX_EPISODE_STEPS[name])
