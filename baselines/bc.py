"""Behaviour cloning from expert demonstrations (state observations).

The demonstrations are recorded in memory by :func:`stagegym.data.record_rollouts` (the same recorder,
episodes and labels as a ``stagegym demos collect`` file) and read as :class:`stagegym.data.Transitions`;
or, with ``data=``, read from a recorded dataset: an HDF5 file or a Minari dataset (folder or
``minari:<id>``), both loaded by :func:`stagegym.data.load` into the same :class:`~stagegym.data.Dataset`.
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
from stagegym.data import Dataset, DatasetError, Transitions, load, record_rollouts


def _state(obs) -> np.ndarray:
    if isinstance(obs, dict):
        if "state" not in obs:
            raise ValueError("this baseline needs a state observation: make the env with obs_mode='state' or 'pixels+state'.")
        return np.asarray(obs["state"])
    return np.asarray(obs)


def expert_demos(make_env: EnvFactory, episodes: int, *, seed: int, noise: float, pixels: bool = False, data: str | Path | None = None) -> Dataset:
    """Successful expert episodes to imitate: ``episodes`` recorded now (seeds from ``seed`` on), or every
    successful expert episode of the dataset ``data`` (HDF5 or Minari), refused if it was recorded on
    another env, or (``pixels``) with another camera or image size than ``make_env``'s."""
    if data is None:
        return record_rollouts(make_env, episodes, seed=seed, noise=noise, pixels=pixels)
    probe = make_env()
    try:
        base = probe.unwrapped
        env_id, size, camera = base.task.env_id, (base.width, base.height), base.camera
        space = probe.observation_space
        state_space = space["state"] if hasattr(space, "spaces") and "state" in space.spaces else space
        state_dim = state_space.shape[0] if len(getattr(state_space, "shape", ()) or ()) == 1 else None
    finally:
        probe.close()
    ds = load(data, expect_env_id=env_id, expect_size=size if pixels else None, expect_camera=camera if pixels else None).expert()
    if not ds.episodes:
        raise DatasetError(f"{data} holds no successful expert episode to imitate; record some with `stagegym demos collect {env_id} -n 20`.")
    dims = {ep.state.shape[1] for ep in ds.episodes if ep.state is not None}
    if state_dim is not None and dims and dims != {int(state_dim)}:
        raise DatasetError(f"{data}: state observations have {sorted(dims)} entries, {env_id} observes {state_dim}; re-record the dataset.")
    return ds


def expert_transitions(make_env: EnvFactory, episodes: int, *, seed: int, noise: float, data: str | Path | None = None) -> Transitions:
    """State transitions of ``episodes`` successful expert episodes (seeds from ``seed`` on; no images), or of
    a dataset's (``data``, see :func:`expert_demos`)."""
    return expert_demos(make_env, episodes, seed=seed, noise=noise, data=data).transitions()


class BCAgent(Agent):
    """Regress the expert's actions on the state (MSE, tanh head).

    ``episodes`` demonstrations are played by the scripted expert with action ``noise`` (which
    shows the learner how the expert recovers from small errors); with ``data`` (an HDF5 file, a Minari
    dataset folder or ``minari:<id>``) the dataset's successful expert episodes are cloned instead.
    """

    name = "bc"
    cost: ClassVar[int] = 1
    doc: ClassVar[str] = "behaviour cloning from expert demos"

    def __init__(
        self, episodes: int = 20, noise: float = 0.1, epochs: int = 60, hidden: tuple[int, ...] = (256, 256), data: str | None = None
    ) -> None:
        super().__init__()
        self.episodes, self.noise, self.epochs, self.hidden, self.data = episodes, noise, epochs, hidden, data
        self.net: Regressor | None = None
        self.losses: list[float] = []

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        t0 = time.perf_counter()
        episodes = int(budget.extra("demos", self.episodes))  # a grid may budget the demonstrations per run
        ds = expert_demos(make_env, episodes, seed=100_000 + 1000 * seed, noise=self.noise, data=self.data)
        demos = ds.transitions()
        self.net, self.losses = fit_regressor(demos.obs, demos.actions, epochs=self.epochs, seed=seed, hidden=self.hidden)
        self.stats = {"demos": float(len(ds)), "demo_steps": float(len(demos)), "train_seconds": time.perf_counter() - t0}
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            torch.save(self.net.state_dict(), Path(log_dir) / f"{self.name}.pt")

    def policy(self, env: gym.Env) -> Policy:
        if self.net is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        net = self.net
        return FunctionPolicy(lambda obs: net.predict(_state(obs).astype(np.float32)))
