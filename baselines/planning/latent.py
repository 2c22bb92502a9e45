"""The BODA paper's structured latent variable model and MPC-CEM in its latent space (section III.B).

The model (eqs. 1-4, after Lee et al.): an unobserved state ``s_t`` with

* prior ``p(s_1) = N(0, I)`` (eq. 1),
* learned Gaussian dynamics ``p(s_{t+1} | s_t, a_t) = N(mu(s_t, a_t), Sigma(s_t, a_t))`` with a
  diagonal Sigma, an MLP predicting the change of the state and its std (eq. 2),
* a convolutional decoder ``p(o_t | s_t)`` on 64x64 RGB frames (a Gaussian of fixed std around
  the decoded image),
* a mean-field convolutional encoder ``q(s_{1:T}; o_{1:T}) = prod_t q(s_t; o_t)`` (eq. 3),

trained by maximising the ELBO (eq. 4): reconstruction, minus ``KL(q(s_1|o_1) || p(s_1))``, minus
``sum_t KL(q(s_{t+1}|o_{t+1}) || p(s_{t+1}|s_t, a_t))`` with ``s_t`` sampled from ``q``.

Data: an in-memory :class:`stagegym.data.Dataset` (:func:`stagegym.data.record_rollouts`) of the
task's scripted expert with action noise (the demonstrations) plus random-action episodes
(interaction), on a pixel twin of the env (:func:`pixel_env`). The frame on which each demonstration
stage was completed is that stage's *instruction image* (:func:`stagegym.data.instruction_images`).

Planning (:class:`LatentCEMPlanner`): encode the current frame, roll the dynamics means forward
for every candidate action sequence in one batched torch call, and score with the negative latent
distance to the encoded instruction image of the current stage (or a provided reward head on the
predicted latents). The CEM search itself is the sim planner's (:func:`~stagegym.baselines.planning.cem_search`);
the stage-wise loop too (:class:`~stagegym.baselines.planning.StageLoop`), with a latent stage
classifier ``exp(-(d / scale)^2)`` of the distance ``d`` to the stage's goal latent (``scale`` is
the median distance of the demonstration frames to it) and the oracle judge by default.

Files: :meth:`LatentModel.save` writes a plain dict of tensors and numbers with ``torch.save``;
:meth:`LatentModel.load` reads it with ``torch.load(weights_only=True)`` (no pickled code runs),
and a file that is not one raises ``ValueError`` saying so.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from stagegym.baselines.planning.latent_model import LatentModel, LatentModelConfig, pixel_env, stage_instructions, train_model
from stagegym.contracts import Agent, Budget, EnvFactory, Policy
from stagegym.data import Dataset, record_rollouts
from stagegym.baselines.planning import (
    CEMConfig,
    Judge,
    StageLoop,
    StageLoopConfig,
    cem_search,
    default_hold_dims,
    oracle_judge,
)
from stagegym.envs.base import StageEnv
from stagegym.sim.render import CameraRenderer

#: maps predicted latents ``(K, H, latent_dim)`` to per-step rewards ``(K, H)``
RewardHead = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class LatentAgentConfig:
    """Settings of :class:`LatentCEMAgent`.

    Attributes:
        model: architecture (``action_dim`` is taken from the env).
        demos: expert demonstration episodes to collect.
        random_episodes: random-action episodes to collect (interaction data for the dynamics).
        max_episode_steps: cap on each collected episode.
        expert_noise: std of the Gaussian noise on the expert's actions.
        camera: observation camera of the frames (None: the env's default).
        train_steps: gradient steps (fewer if the Budget's wall time runs out first).
        batch_size: sequences per gradient step.
        seq_len: frames per training sequence.
        lr: Adam learning rate.
        torch_threads: torch threads while training (None: leave torch's setting).
        planner: CEM settings for the latent planner (``population``, ``elites``, ``iterations``,
            ``horizon``, ``replan_every``, ``init_std``, ``min_std``, ``momentum``, ``keep_elites``,
            ``noise_correlation``, ``warm_start``, ``warm_pad``, ``execute``, ``scoring``, ``seed``,
            ``stagewise`` and ``stage_loop`` apply; the sim-only fields are ignored).
    """

    model: LatentModelConfig = field(default_factory=LatentModelConfig)
    demos: int = 4
    random_episodes: int = 4
    max_episode_steps: int = 200
    expert_noise: float = 0.1
    camera: str | None = None
    train_steps: int = 2000
    batch_size: int = 16
    seq_len: int = 8
    lr: float = 1e-3
    torch_threads: int | None = 1
    planner: CEMConfig = field(
        default_factory=lambda: CEMConfig(
            population=128, elites=12, horizon=10, replan_every=2, stagewise=True,
            stage_loop=StageLoopConfig(alpha=0.8, patience=20, reset_replans=3),
        )
    )

    def validate(self) -> None:
        self.model.validate()
        for name in ("max_episode_steps", "train_steps", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"LatentAgentConfig.{name} must be >= 1; got {getattr(self, name)}.")
        if self.demos < 1:
            raise ValueError(f"LatentAgentConfig.demos must be >= 1 (the instruction images come from them); got {self.demos}.")
        if self.random_episodes < 0 or self.expert_noise < 0:
            raise ValueError("LatentAgentConfig.random_episodes and expert_noise must be >= 0.")
        if self.seq_len < 2:
            raise ValueError(f"LatentAgentConfig.seq_len must be >= 2 (the dynamics term needs a transition); got {self.seq_len}.")
        if not self.lr > 0:
            raise ValueError(f"LatentAgentConfig.lr must be > 0; got {self.lr}.")
        self.planner.validate()


# ====================================================================== planning in latent space
class LatentGoalScore:
    """Latent stage classifier ``exp(-(d / scale_s)^2)`` of the distance ``d`` of the encoded frame to stage
    ``s``'s goal latent; the stage-wise loop's threshold ``alpha`` applies to it."""

    needs_obs = True

    def __init__(self, planner: LatentCEMPlanner) -> None:
        self.planner = planner

    def __call__(self, env: StageEnv, stage: int, obs: Any | None) -> float:
        del env
        z, _ = self.planner.model.encode(self.planner.frame(obs))
        d = float(np.linalg.norm(z[0] - self.planner.goals[stage]))
        return math.exp(-((d / self.planner.scales[stage]) ** 2))


class LatentCEMPlanner:
    """MPC-CEM in the learned latent space, bound to one env: ``planner(obs) -> action``.

    Args:
        env: the env it acts in. Frames come from the observation when it holds 64x64 pixels
            (``obs_mode="pixels"`` or ``"pixels+state"``); otherwise the planner renders the
            training camera itself from ``env.unwrapped`` (what the pixel env would observe).
        model: the trained latent model.
        goals: goal latent per stage ``(num_stages, latent_dim)``.
        scales: distance scale per stage of the latent classifier.
        config: CEM settings (see :class:`LatentAgentConfig`).
        camera: camera of the frames, for rendering them from a state env.
        reward_head: optional reward on predicted latents ``(K, H, D) -> (K, H)`` replacing the
            goal distance (summed over the horizon, or its last step with ``scoring="terminal"``).
        judge: stage judge of the stage-wise loop (default: the oracle).
    """

    def __init__(
        self,
        env: gym.Env,
        model: LatentModel,
        goals: np.ndarray,
        scales: np.ndarray,
        config: CEMConfig,
        *,
        camera: str | None = None,
        reward_head: RewardHead | None = None,
        judge: Judge | None = None,
    ) -> None:
        config.validate()
        self.env, self.model, self.config = env, model, config
        self.base = env.unwrapped
        self.goals = np.asarray(goals, dtype=np.float32)
        self.scales = np.asarray(scales, dtype=np.float64)
        space = env.action_space
        if space.shape != (model.config.action_dim,):
            raise ValueError(
                f"the model was trained for actions of shape ({model.config.action_dim},); the env has {space.shape}."
            )
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.reward_head = reward_head
        self.camera = camera
        self.hold_dims = default_hold_dims(env) if config.hold_dims is None else tuple(config.hold_dims)
        self._renderer: CameraRenderer | None = None
        num_stages = len(self.goals)
        self.stage_loop: StageLoop | None = None
        if config.stagewise:
            self.stage_loop = StageLoop(num_stages, config.stage_loop, LatentGoalScore(self), judge or oracle_judge)
        self.rng = np.random.default_rng(config.seed)
        self._reset_plan()

    def _reset_plan(self) -> None:
        self._mean = np.zeros((self.config.horizon, len(self.low)))
        self._prev_best: np.ndarray | None = None
        self._queue: list[np.ndarray] = []
        if self.stage_loop is not None:
            self.stage_loop.reset()

    def frame(self, obs: Any) -> np.ndarray:
        """The 64x64 RGB frame of an observation (rendered from the env when the observation has none)."""
        size = self.model.config.image_size
        pix = obs.get("pixels") if isinstance(obs, dict) else obs
        if isinstance(pix, np.ndarray) and pix.ndim == 3 and pix.dtype == np.uint8:
            if pix.shape != (size, size, 3):
                raise ValueError(f"the latent model takes {size}x{size} frames; the env observes {pix.shape[:2]}.")
            return pix
        if self._renderer is None:
            base = self.base
            camera = self.camera or base.task.cameras[0]
            self._renderer = CameraRenderer(base.model, camera, size, size, fast=True)
        return self._renderer.rgb(self.base.data)

    def reset(self) -> None:
        """Forget the plan and the stage loop's progress (called after every env reset)."""
        self._reset_plan()

    def __call__(self, obs: Any) -> np.ndarray:
        if not self._queue:
            self._queue = list(self.plan(obs))
        return self._queue.pop(0).astype(np.float32)

    def plan(self, obs: Any) -> np.ndarray:
        """CEM over action sequences scored by the dynamics rolled out from the encoded frame."""
        cfg = self.config
        stage = 0
        if self.stage_loop is not None:
            stage = self.stage_loop.update(self.env, self.base, obs, self.base.elapsed_steps)
        z0, _ = self.model.encode(self.frame(obs))
        state = torch.as_tensor(z0)
        goal = torch.as_tensor(self.goals[min(stage, len(self.goals) - 1)])
        terminal = cfg.scoring == "terminal"

        def score(cand: np.ndarray) -> np.ndarray:
            acts = torch.as_tensor(cand, dtype=torch.float32)
            latents = self.model.predict(state.expand(len(cand), -1), acts)
            if self.reward_head is not None:
                r = self.reward_head(latents)
            else:
                r = -torch.linalg.vector_norm(latents - goal, dim=-1)
            r = r[:, -1] if terminal else r.mean(dim=1)
            return r.double().numpy()

        search = cem_search(score, self._mean, cfg, self.rng, self.low, self.high, self._prev_best, self.hold_dims)
        if cfg.warm_start:
            self._mean, self._prev_best = search.next_mean, search.next_best
        return search.actions


# ====================================================================== the agent
class LatentCEMAgent(Agent):
    """BODA's learner: the structured latent model trained on demonstrations and interaction, then
    stage-wise MPC-CEM in its latent space towards the encoded instruction images."""

    name = "cem-latent"

    def __init__(
        self,
        config: LatentAgentConfig | None = None,
        *,
        reward_head: RewardHead | None = None,
        judge: Judge | None = None,
    ) -> None:
        super().__init__()
        self.config = config if config is not None else LatentAgentConfig()
        self.config.validate()
        self.reward_head = reward_head
        self.judge = judge
        self.model: LatentModel | None = None
        self.goals: np.ndarray | None = None
        self.scales: np.ndarray | None = None
        self.instructions: tuple[np.ndarray, np.ndarray] | None = None
        self.losses: list[float] = []
        self._seed = self.config.planner.seed
        self._camera: str | None = self.config.camera

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        cfg = self.config
        t0 = time.perf_counter()
        env = make_env()
        size = cfg.model.image_size
        data = record_rollouts(
            lambda: pixel_env(env, size, cfg.camera),
            ["expert"] * cfg.demos + ["random"] * cfg.random_episodes,
            seed=seed,
            noise=cfg.expert_noise,
            successful_only=False,
            max_steps=cfg.max_episode_steps,
            step_budget=budget.env_steps,
        )
        env.close()
        self._camera = data.meta.camera
        num_stages = data.num_stages
        model_cfg = LatentModelConfig(**{**asdict(cfg.model), "action_dim": int(data[0].actions.shape[1])})
        torch.manual_seed(seed)
        self.model = LatentModel(model_cfg)
        remaining = max(budget.wall_time_s - (time.perf_counter() - t0), 0.0)
        self.losses = train_model(
            self.model, data, steps=cfg.train_steps, batch_size=cfg.batch_size, seq_len=cfg.seq_len,
            lr=cfg.lr, seed=seed, wall_time_s=remaining, threads=cfg.torch_threads,
        )
        self.instructions = stage_instructions(data)
        self._fit_goals(data, num_stages)
        self._seed = seed
        self.stats.update(
            {
                "train_steps": float(sum(ep.num_steps for ep in data)),
                "gradient_steps": float(len(self.losses)),
                "train_seconds": time.perf_counter() - t0,
                "final_loss": self.losses[-1],
            }
        )
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            self.save(Path(log_dir) / "latent_model.pt")

    def _fit_goals(self, data: Dataset | None, num_stages: int) -> None:
        """Goal latent per stage (mean encoding of its instruction images) and the classifier's scale."""
        images, stages = self.instructions
        z, _ = self.model.encode(images)
        goals = np.zeros((num_stages, z.shape[1]), dtype=np.float32)
        for s in range(num_stages):
            if not (stages == s).any():
                raise ValueError(f"no demonstration completed stage {s}: it has no instruction image.")
            goals[s] = z[stages == s].mean(axis=0)
        scales = np.ones(num_stages)
        if data is not None:
            frames = np.concatenate([ep.pixels for ep in data if ep.is_expert])
            zf, _ = self.model.encode(frames)
            for s in range(num_stages):
                scales[s] = max(float(np.median(np.linalg.norm(zf - goals[s], axis=1))), 1e-6)
        self.goals, self.scales = goals, scales

    def policy(self, env: gym.Env) -> Policy:
        if self.model is None:
            raise RuntimeError("LatentCEMAgent.policy() needs a model: call learn() or load() first.")
        cfg = replace(self.config.planner, seed=self._seed)
        return LatentCEMPlanner(
            env, self.model, self.goals, self.scales, cfg,
            camera=self._camera, reward_head=self.reward_head, judge=self.judge,
        )

    def save(self, path: str | Path) -> None:
        if self.model is None:
            raise RuntimeError("nothing to save: call learn() first.")
        images, stages = self.instructions
        self.model.save(
            path,
            extras={
                "instruction_images": torch.as_tensor(images),
                "instruction_stages": torch.as_tensor(stages),
                "goal_scales": torch.as_tensor(self.scales),
            },
            meta={"seed": int(self._seed), "camera": str(self._camera or "")},
        )

    def load(self, path: str | Path) -> LatentCEMAgent:
        model, extras = LatentModel.load(path)
        missing = {"instruction_images", "instruction_stages", "goal_scales"} - set(extras)
        if missing:
            raise ValueError(f"{path}: latent model file without the agent's {sorted(missing)}.")
        self.model = model
        self._seed = int(model.meta.get("seed", self._seed))
        self._camera = str(model.meta.get("camera", "")) or None
        self.instructions = (extras["instruction_images"].numpy(), extras["instruction_stages"].numpy())
        num_stages = len(extras["goal_scales"])
        self._fit_goals(None, num_stages)
        self.scales = extras["goal_scales"].numpy().astype(np.float64)
        return self
