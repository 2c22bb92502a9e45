"""Behaviour cloning from expert demonstrations (state observations).

The demonstrations are recorded in memory by :func:`stagegym.data.record_rollouts` (the same recorder,
episodes and labels as a ``stagegym demos collect`` file) and read as :class:`stagegym.data.Transitions`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import torch

from stagegym.baselines.nets import Regressor, fit_regressor
from stagegym.contracts import Agent, Budget, EnvFactory, FunctionPolicy, Policy
from stagegym.data import Transitions, record_rollouts


def _state(obs) -> np.ndarray:
    if isinstance(obs, dict):
        if "state" not in obs:
            raise ValueError("this baseline needs a state observation: make the env with obs_mode='state' or 'pixels+state'.")
        return np.asarray(obs["state"])
    return np.asarray(obs)


def expert_transitions(make_env: EnvFactory, episodes: int, *, seed: int, noise: float) -> Transitions:
    """State transitions of ``episodes`` successful expert episodes (seeds from ``seed`` on; no images)."""
    return record_rollouts(make_env, episodes, seed=seed, noise=noise, pixels=False).transitions()


class BCAgent(Agent):
    """Regress the expert's actions on the state (MSE, tanh head).

    ``episodes`` demonstrations are played by the scripted expert with action ``noise`` (which
    shows the learner how the expert recovers from small errors).
    """

    name = "bc"
    cost: ClassVar[int] = 1
    doc: ClassVar[str] = "behaviour cloning from expert demos"

    def __init__(self, episodes: int = 20, noise: float = 0.1, epochs: int = 60, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.episodes, self.noise, self.epochs, self.hidden = episodes, noise, epochs, hidden
        self.net: Regressor | None = None
        self.losses: list[float] = []

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        t0 = time.perf_counter()
        episodes = int(budget.extra("demos", self.episodes))  # a grid may budget the demonstrations per run
        demos = expert_transitions(make_env, episodes, seed=100_000 + 1000 * seed, noise=self.noise)
        self.net, self.losses = fit_regressor(demos.obs, demos.actions, epochs=self.epochs, seed=seed, hidden=self.hidden)
        self.stats = {"demos": float(episodes), "demo_steps": float(len(demos)), "train_seconds": time.perf_counter() - t0}
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            torch.save(self.net.state_dict(), Path(log_dir) / f"{self.name}.pt")

    def policy(self, env: gym.Env) -> Policy:
        if self.net is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        net = self.net
        return FunctionPolicy(lambda obs: net.predict(_state(obs).astype(np.float32)))
