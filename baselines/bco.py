"""Behavioural cloning from observation (BCO): learn an inverse dynamics model from the agent's own
interaction, use it to label observation-only demonstrations with actions, then clone them."""

from __future__ import annotations

import time
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np

from stagegym.baselines.bc import _state, expert_transitions
from stagegym.baselines.nets import Regressor, fit_regressor
from stagegym.contracts import Agent, Budget, EnvFactory, FunctionPolicy, Policy


def collect_interaction(make_env: EnvFactory, steps: int, seed: int, act=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, a, s') from ``steps`` env steps with random actions (or ``act(obs)`` plus exploration noise)."""
    env = make_env()
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    s, a, s2 = [], [], []
    episode = 0
    for _ in range(steps):
        if act is None:
            action = rng.uniform(-1, 1, env.action_space.shape)
        else:
            action = np.clip(act(obs) + rng.normal(0, 0.3, env.action_space.shape), -1, 1)
        nxt, _, terminated, truncated, _ = env.step(action.astype(np.float32))
        s.append(_state(obs))
        a.append(action)
        s2.append(_state(nxt))
        obs = nxt
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=seed + episode)
    env.close()
    return np.asarray(s, np.float32), np.asarray(a, np.float32), np.asarray(s2, np.float32)


def _pairs(s: np.ndarray, s2: np.ndarray, dims: int | None = None) -> np.ndarray:
    """Inverse-model input: the state and its change, restricted to the first ``dims`` entries."""
    s, s2 = s[:, :dims], s2[:, :dims]
    return np.concatenate([s, s2 - s], axis=1)


class BCOAgent(Agent):
    """BCO(alpha): ``rounds`` rounds of (interaction -> inverse model -> relabel demos -> BC).

    The first round explores with random actions; later rounds act with the current clone plus
    noise, so the inverse model sees states near the demonstrations (the alpha variant of BCO).
    The demonstrations' actions are never used, only their observations. The inverse model reads
    the robot's own part of the observation (``proprio_dim`` entries: joints, tool, controller
    target) and its change: the action moves the robot, the objects only follow, and object terms
    would make the model extrapolate from random play to the demonstrations' states. ``data`` (an HDF5
    file, a Minari dataset folder or ``minari:<id>``) supplies the demonstrations instead of the expert.
    """

    name = "bco"
    cost: ClassVar[int] = 1
    doc: ClassVar[str] = "behaviour cloning from observation (inverse dynamics from own interaction)"

    def __init__(self, episodes: int = 20, rounds: int = 2, epochs: int = 60, data: str | None = None) -> None:
        super().__init__()
        self.episodes, self.rounds, self.epochs, self.data = episodes, rounds, epochs, data
        self.net: Regressor | None = None
        self.inverse: Regressor | None = None
        self.inverse_error: float = float("nan")
        self.dims: int | None = None

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        t0 = time.perf_counter()
        demos = expert_transitions(make_env, self.episodes, seed=100_000 + 1000 * seed, noise=0.1, data=self.data)
        per_round = max(budget.env_steps // self.rounds, 200)
        probe = make_env()
        dims = getattr(probe.unwrapped, "proprio_dim", None)
        probe.close()
        self.dims = dims
        data_s, data_a, data_s2 = [], [], []
        for r in range(self.rounds):
            act = None if self.net is None else self.net.predict
            s, a, s2 = collect_interaction(make_env, per_round, seed=seed * 7919 + r, act=act)
            data_s.append(s)
            data_a.append(a)
            data_s2.append(s2)
            x = _pairs(np.concatenate(data_s), np.concatenate(data_s2), dims)
            self.inverse, _ = fit_regressor(x, np.concatenate(data_a), epochs=self.epochs, seed=seed + r)
            inferred = self.inverse.predict(_pairs(demos.obs, demos.next_obs, dims))
            self.net, _ = fit_regressor(demos.obs, inferred, epochs=self.epochs, seed=seed + r)
        # how well the inverse model recovers the (hidden) expert actions: a diagnostic only
        self.inverse_error = float(np.abs(self.inverse.predict(_pairs(demos.obs, demos.next_obs, dims)) - demos.actions).mean())
        self.stats = {
            "interaction_steps": float(per_round * self.rounds),
            "inverse_mae": self.inverse_error,
            "train_seconds": time.perf_counter() - t0,
        }

    def policy(self, env: gym.Env) -> Policy:
        if self.net is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        net = self.net
        return FunctionPolicy(lambda obs: net.predict(_state(obs).astype(np.float32)))
