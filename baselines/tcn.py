"""Time-contrastive networks (TCN) as an imitation baseline: PPO on the ``tcn`` reward plugin.

The agent records expert demonstrations with camera frames (:func:`stagegym.data.record_rollouts`),
fits a :class:`~stagegym.wrappers.tcn.TCNRewardModel` on them (the distance of the current frame's
embedding to the demonstrations' mean embedding at the same progress), and trains PPO on the state
observation under that reward (:class:`~stagegym.wrappers.base.LearnedReward`, which renders the
observation camera itself when the env observes states). The reward is the registered plugin's, so
``--reward tcn`` with the saved model reproduces it for any other agent.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from stagegym.contracts import Agent, Budget, EnvFactory, Policy
from stagegym.baselines.bc import expert_demos
from stagegym.wrappers.base import LearnedReward
from stagegym.wrappers.tcn import TCNRewardConfig, TCNRewardModel


class TCNAgent(Agent):
    """Fit the TCN reward on ``episodes`` expert demonstrations, then PPO on it (state policy).

    ``iters`` sets the embedding's optimiser steps (``reward`` its other settings); ``ppo_kwargs`` go to
    SB3's PPO. After :meth:`learn`, :attr:`reward_model` is the fitted model; with a ``log_dir`` it is
    also saved there as ``tcn_reward.zip``, a file ``--reward tcn`` loads. ``data`` (an HDF5 file, a
    Minari dataset folder or ``minari:<id>``, recorded from the env's camera at its image size) supplies
    the demonstrations instead of the expert.
    """

    name = "tcn"
    cost: ClassVar[int] = 2
    doc: ClassVar[str] = "time-contrastive embedding reward + PPO"

    def __init__(
        self,
        episodes: int = 10,
        iters: int = 300,
        ppo_kwargs: dict[str, Any] | None = None,
        reward: TCNRewardConfig | None = None,
        data: str | None = None,
    ) -> None:
        super().__init__()
        self.episodes, self.iters, self.data = episodes, iters, data
        self.ppo_kwargs = dict(ppo_kwargs or {})
        self.reward_config = replace(reward if reward is not None else TCNRewardConfig(), steps=iters)
        self.reward_model: TCNRewardModel | None = None
        self.rl = None

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        from stagegym.baselines.sb3 import PPOAgent

        t0 = time.perf_counter()
        demos = expert_demos(make_env, self.episodes, seed=200_000 + 1000 * seed, noise=0.1, pixels=True, data=self.data)
        model = TCNRewardModel(replace(self.reward_config, seed=seed)).fit(demos)
        self.reward_model = model
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            model.save(Path(log_dir) / "tcn_reward.zip")

        def tcn_env() -> gym.Env:
            return LearnedReward(make_env(), model)

        self.rl = PPOAgent(algo_kwargs=self.ppo_kwargs)
        self.rl.learn(tcn_env, budget=budget, seed=seed, log_dir=log_dir)
        self.curve = self.rl.curve
        self.stats = {**self.rl.stats, "tcn_final_loss": float(np.mean(model.losses[-20:])), "train_seconds": time.perf_counter() - t0}

    def policy(self, env: gym.Env) -> Policy:
        if self.rl is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        return self.rl.policy(env)
