"""The agent contract every method the benchmark runs follows (SB3 algorithms, planners, imitation baselines)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

#: makes a fresh env with the run's reward plugin already applied
EnvFactory = Callable[[], gym.Env]
#: maps an observation to an action, bound to one env instance (planners read its simulator state)
Policy = Callable[[Any], np.ndarray]


@dataclass(frozen=True)
class Budget:
    """Limits of one training run. ``env_steps``: interaction steps (SB3, data collection);
    ``planner_iterations``: CEM iterations per planning step; ``wall_time_s``: stop training after this."""

    env_steps: int = 10_000
    planner_iterations: int = 3
    wall_time_s: float = 600.0


class Agent(ABC):
    """A method the benchmark can train and evaluate.

    ``learn`` trains with at most ``budget`` (a planner may only fit a model, or do nothing);
    ``policy(env)`` returns an acting function for one evaluation env (the env comes from the same
    factory, so it carries the run's reward plugin). Agents report ``stats`` (e.g. ``train_steps``,
    ``train_seconds``) for the results table.
    """

    name: str = ""

    def __init__(self) -> None:
        self.stats: dict[str, float] = {}

    @abstractmethod
    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None: ...

    @abstractmethod
    def policy(self, env: gym.Env) -> Policy: ...
