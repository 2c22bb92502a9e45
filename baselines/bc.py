"""Behaviour cloning from expert demonstrations (state observations)."""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from stagegym.contracts import Agent, Budget, EnvFactory, Policy
from stagegym.baselines.demos import collect_expert_demos
from stagegym.baselines.nets import Regressor, fit_regressor


def _state(obs) -> np.ndarray:
    if isinstance(obs, dict):
        if "state" not in obs:
            raise ValueError("this baseline needs a state observation: make the env with obs_mode='state' or 'pixels+state'.")
        return np.asarray(obs["state"])
    return np.asarray(obs)


class BCAgent(Agent):
    """Regress the expert's actions on the state (MSE, tanh head).

    ``episodes`` demonstrations are played by the scripted expert with action ``noise`` (which
    shows the learner how the expert recovers from small errors).
    """

    name = "bc"

    def __init__(self, episodes: int = 20, noise: float = 0.1, epochs: int = 60, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.episodes, self.noise, self.epochs, self.hidden = episodes, noise, epochs, hidden
        self.net: Regressor | None = None
        self.losses: list[float] = []

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        t0 = time.perf_counter()
        demos = collect_expert_demos(make_env, self.episodes, seed=100_000 + 1000 * seed, noise=self.noise)
        self.net, self.losses = fit_regressor(demos.obs, demos.actions, epochs=self.epochs, seed=seed, hidden=self.hidden)
        self.stats = {"demo_steps": float(len(demos)), "train_seconds": time.perf_counter() - t0}
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            torch.save(self.net.state_dict(), Path(log_dir) / f"{self.name}.pt")

    def policy(self, env: gym.Env) -> Policy:
        if self.net is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        net = self.net
        return lambda obs: net.predict(_state(obs).astype(np.float32))
