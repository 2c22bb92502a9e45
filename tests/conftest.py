"""Shared fixtures. Importing stagegym picks a headless GL backend before MuJoCo loads."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import stagegym
from stagegym.envs.registry import register_env
from stagegym.templates.env import TemplateReachEnv

#: every registered env, plus the template env a newcomer copies (it must pass the same suite)
TEMPLATE_ENV_ID = register_env(TemplateReachEnv)
ENV_IDS = [*stagegym.env_ids(), TEMPLATE_ENV_ID]


def rollout(env: gym.Env, actions: np.ndarray, seed: int):
    """Reset with ``seed`` and play ``actions``; return the list of (obs, reward, terminated, truncated, info)."""
    out = [env.reset(seed=seed)]
    for a in actions:
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            break
    return out


def play_expert(env_id: str, seed: int, mistake: str | None = None, noise: float = 0.0, max_steps: int = 400):
    """Run the scripted expert for one episode; return (unwrapped env, final info, stage_completed events)."""
    env = gym.make(env_id)
    obs, info = env.reset(seed=seed)
    expert = env.unwrapped.expert(noise=noise, mistake=mistake, seed=seed)
    events = []
    for _ in range(max_steps):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        if info["stage_completed"] >= 0:
            events.append(info["stage_completed"])
        if terminated or truncated:
            break
    return env.unwrapped, info, events


def run_expert(env_id: str, seed: int, mistake: str | None = None, noise: float = 0.0, max_steps: int = 400):
    """:func:`play_expert` without the env: (final info, stage_completed events)."""
    env, info, events = play_expert(env_id, seed, mistake=mistake, noise=noise, max_steps=max_steps)
    env.close()
    return info, events


@pytest.fixture(params=ENV_IDS)
def env_id(request) -> str:
    return request.param
