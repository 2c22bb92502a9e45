"""The reward-plugin contract: RewardModel, the LearnedReward wrapper, and the plugin registry.

A *reward plugin* is a named factory ``factory(env, **kwargs) -> gymnasium.Env`` that returns the env
wrapped so that ``reward`` is the plugin's reward and ``info["env_reward"]`` keeps the env's own.
Plugins register in the entry-point group ``stagegym.rewards`` (the built-ins too), so a third
party's package adds one with, in its pyproject::

    [project.entry-points."stagegym.rewards"]
    my-reward = "my_package.rewards:make_my_reward"

and ``make_reward("my-reward", env)`` or ``stagegym bench --reward my-reward`` resolve it like ours.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

ENTRY_POINT_GROUP = "stagegym.rewards"

RewardFactory = Callable[..., gym.Env]


@dataclass
class RewardOutput:
    """Batched output of :meth:`RewardModel.score`.

    ``reward``: float array ``(B,)``; ``stage``: int array ``(B,)`` of the predicted stage, or None
    for rewards without a stage estimate; ``extras``: named ``(B, ...)`` diagnostics.
    """

    reward: np.ndarray
    stage: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)


class RewardModel(ABC):
    """A reward learned from demonstrations. It sees observations only, never ground-truth info."""

    name: str = ""

    @abstractmethod
    def fit(self, dataset: Any) -> RewardModel:
        """Fit on a demonstration dataset; return self."""

    @abstractmethod
    def score(self, observations: Any) -> RewardOutput:
        """Score a batch of observations (arrays with a leading batch axis, or dicts of them)."""

    @abstractmethod
    def save(self, path: str | Path) -> None:
        """Write the model; files must load without running code (no pickle)."""

    @classmethod
    @abstractmethod
    def load(cls, path: str | Path) -> RewardModel:
        """Read a model written by :meth:`save`."""

    def reset(self) -> None:
        """Forget per-episode memory (smoothing, stage-order logic); called on env reset."""


def _batch(obs: Any) -> Any:
    if isinstance(obs, dict):
        return {k: np.asarray(v)[None] for k, v in obs.items()}
    return np.asarray(obs)[None]


class LearnedReward(gym.Wrapper):
    """Replace the env's reward with a :class:`RewardModel`'s, scored from the observation.

    The env's own reward goes to ``info["env_reward"]``, the model's stage estimate (if any) to
    ``info["reward_stage"]``, and its extras to ``info["reward_<name>"]``.
    """

    def __init__(self, env: gym.Env, model: RewardModel) -> None:
        super().__init__(env)
        self.model = model

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.model.reset()
        return obs, info

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        out = self.model.score(_batch(obs))
        info = dict(info)
        info["env_reward"] = float(env_reward)
        if out.stage is not None:
            info["reward_stage"] = int(out.stage[0])
        for key, value in out.extras.items():
            info[f"reward_{key}"] = np.asarray(value)[0]
        return obs, float(out.reward[0]), terminated, truncated, info


class EnvReward(gym.Wrapper):
    """The env's own reward, ``sparse`` or ``dense``, whatever ``reward_type`` the env was made with.

    Both are functions of the ground truth the env reports (``stage_completed``, ``potential``), so this
    wrapper may read them: it is the reference the learned rewards are compared against.
    """

    def __init__(self, env: gym.Env, kind: str) -> None:
        if kind not in ("sparse", "dense"):
            raise ValueError(f"EnvReward kind must be 'sparse' or 'dense', got {kind!r}")
        super().__init__(env)
        self.kind = kind
        self._potential = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._potential = float(info["potential"])
        return obs, info

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["env_reward"] = float(env_reward)
        if self.kind == "sparse":
            reward = 1.0 if info["stage_completed"] >= 0 else 0.0
        else:
            reward = float(info["potential"]) - self._potential
        self._potential = float(info["potential"])
        return obs, reward, terminated, truncated, info


def sparse(env: gym.Env) -> gym.Env:
    """+1 per stage completed (the env's sparse reward)."""
    return EnvReward(env, "sparse")


def dense(env: gym.Env) -> gym.Env:
    """Potential-based shaping on ground-truth stage progress (the env's dense reward)."""
    return EnvReward(env, "dense")


def available_rewards() -> dict[str, EntryPoint]:
    """Every registered reward plugin, by name (the ``stagegym.rewards`` entry points, not yet loaded)."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def make_reward(name: str, env: gym.Env, **kwargs: Any) -> gym.Env:
    """Wrap ``env`` with the reward plugin registered as ``name``."""
    plugins = available_rewards()
    if name not in plugins:
        raise KeyError(
            f"unknown reward {name!r}; registered: {sorted(plugins)}. Plugins register in the "
            f"'{ENTRY_POINT_GROUP}' entry-point group (reinstall stagegym if a built-in is missing)."
        )
    factory: RewardFactory = plugins[name].load()
    return factory(env, **kwargs)
