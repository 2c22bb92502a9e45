"""The ``teleop-replay`` agent: DCAE + TDNN online generation on its own (``P = 0``), for the bench.

``learn`` fits a :class:`~stagegym.wrappers.teleop.model.TeleopModel` on demonstrations (recorded now from
the scripted operator, or a dataset's, or a model file fitted before) and ``policy`` replays it through
:class:`~stagegym.wrappers.teleop.replay.TeleopPolicy`.
"""

from __future__ import annotations

import time
from dataclasses import fields
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym

from stagegym.contracts import Agent, Budget, EnvFactory, Policy
from stagegym.wrappers.teleop.config import TeleopConfig
from stagegym.wrappers.teleop.model import TeleopModel
from stagegym.wrappers.teleop.replay import TeleopPolicy, check_robot


class TeleopReplayAgent(Agent):
    """Imitation by online generation (the cloth-folding paper): no reinforcement, the demonstrated motion replayed.

    Arguments (``agent_kwargs``): ``episodes`` demonstrations of the scripted operator (``budget.extras["demos"]``
    overrides it) with action ``noise`` (70 and 0.15 by default: the best of the settings compared in
    ``benchmarks/nextage/teleop_selection.jsonl``; the operator's noisy steps show the recoveries), recorded from seeds ``demo_seed`` on (default ``300_000 + 1000 * seed``) on
    the run's env, or on its twin with ``cloth=demo_cloth`` (``"trained"``: demonstrations on the trained cloths,
    evaluation on the run's, e.g. the untrained ones, the paper's Table III);
    or ``data``, a recorded dataset; or ``model_path``, a fitted model file (nothing is trained). Any
    :class:`~stagegym.wrappers.teleop.config.TeleopConfig` field may be given too (``window=``, ``stride=``, ...).
    With a ``log_dir`` the fitted model is saved there as ``teleop_replay.zip``.
    """

    name = "teleop-replay"
    cost: ClassVar[int] = 2
    doc: ClassVar[str] = "DCAE + TDNN online generation from demonstrations (P = 0)"

    def __init__(
        self,
        episodes: int = 70,
        noise: float = 0.15,
        demo_seed: int | None = None,
        demo_cloth: str | None = None,
        data: str | None = None,
        model_path: str | None = None,
        **config: Any,
    ) -> None:
        super().__init__()
        known = {f.name for f in fields(TeleopConfig)}
        unknown = sorted(set(config) - known)
        if unknown:
            raise TypeError(f"teleop-replay agent: unknown arguments {unknown}; it takes episodes, noise, demo_seed, demo_cloth, data, model_path and {sorted(known)}.")
        if "channels" in config:
            config["channels"] = tuple(config["channels"])
        self.episodes, self.noise, self.demo_seed, self.data, self.model_path = int(episodes), float(noise), demo_seed, data, model_path
        self.demo_cloth = demo_cloth
        self.config = TeleopConfig(**config)
        self.config.validate()
        self.model: TeleopModel | None = None

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        t0 = time.perf_counter()
        if self.model_path is not None:
            self.model = TeleopModel.load(self.model_path)
            self.stats = {"train_seconds": time.perf_counter() - t0, "demos": 0.0}
            return
        from stagegym.baselines.bc import expert_demos

        episodes = int(budget.extra("demos", self.episodes))
        start = self.demo_seed if self.demo_seed is not None else 300_000 + 1000 * seed
        demos = expert_demos(self._demo_factory(make_env), episodes, seed=start, noise=self.noise, pixels=True, data=self.data)
        self.model = TeleopModel(self.config).fit(demos)
        self.stats = {
            "demos": float(len(demos.expert())),
            "demo_steps": float(sum(ep.num_steps for ep in demos.expert())),
            "train_seconds": time.perf_counter() - t0,
            "dcae_loss": self.model.losses["dcae"][-1] if self.model.losses["dcae"] else float("nan"),
            "tdnn_loss": self.model.losses["tdnn"][-1],
        }
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            self.model.save(Path(log_dir) / "teleop_replay.zip")

    def _demo_factory(self, make_env: EnvFactory) -> EnvFactory:
        """The run's env factory, or one making its twin on the ``demo_cloth`` cloths (the env's ``copy``)."""
        if self.demo_cloth is None:
            return make_env

        def twin() -> gym.Env:
            env = make_env()
            try:
                return env.unwrapped.copy(cloth=self.demo_cloth)
            finally:
                env.close()

        return twin

    def policy(self, env: gym.Env) -> Policy:
        if self.model is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        check_robot(env)
        return TeleopPolicy(env, self.model)


__all__ = ["TeleopReplayAgent"]
