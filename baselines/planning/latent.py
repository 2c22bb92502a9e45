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
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence

from stagegym.contracts import Agent, Budget, EnvFactory, Policy
from stagegym.data import Dataset, Episode, instruction_images, record_rollouts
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

FILE_FORMAT = "stagegym-latent-model"
FILE_VERSION = 1

#: maps predicted latents ``(K, H, latent_dim)`` to per-step rewards ``(K, H)``
RewardHead = Callable[[torch.Tensor], torch.Tensor]


# ====================================================================== configuration
@dataclass
class LatentModelConfig:
    """Architecture of :class:`LatentModel` (kept small: it trains on a 2-core CPU).

    Attributes:
        action_dim: size of the action vector.
        latent_dim: size of the state ``s_t``.
        image_size: side of the square RGB frames; must be divisible by ``2 ** len(channels)``.
        channels: conv widths of the encoder (each halves the resolution); the decoder mirrors them.
        hidden: width of the dynamics MLP.
        obs_std: std of the Gaussian decoder in [0, 1] pixel units; sets the weight of the
            reconstruction against the KL terms.
        min_std: floor of every predicted std (keeps the KL terms finite).
    """

    action_dim: int = 5
    latent_dim: int = 16
    image_size: int = 64
    channels: tuple[int, ...] = (16, 32, 32, 64)
    hidden: int = 128
    obs_std: float = 0.1
    min_std: float = 1e-2

    def validate(self) -> None:
        if self.action_dim < 1 or self.latent_dim < 1 or self.hidden < 1:
            raise ValueError(
                f"LatentModelConfig: action_dim, latent_dim and hidden must be >= 1; got {self.action_dim}, "
                f"{self.latent_dim}, {self.hidden}."
            )
        if not self.channels or any(c < 1 for c in self.channels):
            raise ValueError(f"LatentModelConfig.channels must be a non-empty tuple of positive ints; got {self.channels}.")
        if self.image_size % (2 ** len(self.channels)) != 0:
            raise ValueError(
                f"LatentModelConfig.image_size={self.image_size} must be divisible by 2**len(channels)="
                f"{2 ** len(self.channels)} (each conv halves the resolution)."
            )
        if not self.obs_std > 0 or not self.min_std > 0:
            raise ValueError(f"LatentModelConfig.obs_std and min_std must be > 0; got {self.obs_std}, {self.min_std}.")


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


# ====================================================================== the model
def _to_float_images(images: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint8 ``(..., H, W, 3)`` frames to float ``(N, 3, H, W)`` in [0, 1]."""
    x = torch.as_tensor(np.asarray(images) if not isinstance(images, torch.Tensor) else images)
    if x.dtype != torch.uint8 or x.shape[-1] != 3:
        raise ValueError(f"frames must be uint8 arrays of shape (..., H, W, 3); got {tuple(x.shape)} {x.dtype}.")
    x = x.reshape(-1, *x.shape[-3:])
    return x.permute(0, 3, 1, 2).float().div_(255.0)


class LatentModel(nn.Module):
    """Encoder ``q(s|o)``, decoder ``p(o|s)`` and dynamics ``p(s'|s, a)`` of the structured latent model."""

    def __init__(self, config: LatentModelConfig) -> None:
        super().__init__()
        config.validate()
        self.config = config
        #: plain values stored beside the weights (see save)
        self.meta: dict[str, str | int | float] = {}
        c, D = config.channels, config.latent_dim
        side = config.image_size // (2 ** len(c))
        self._side = side
        enc: list[nn.Module] = []
        prev = 3
        for ch in c:
            enc += [nn.Conv2d(prev, ch, 4, stride=2, padding=1), nn.ReLU()]
            prev = ch
        self.encoder = nn.Sequential(*enc, nn.Flatten(), nn.Linear(prev * side * side, 2 * D))
        dec: list[nn.Module] = []
        rev = list(c[::-1])
        for ch_in, ch_out in zip(rev, rev[1:] + [3]):
            dec += [nn.ConvTranspose2d(ch_in, ch_out, 4, stride=2, padding=1), nn.ReLU()]
        dec[-1] = nn.Sigmoid()
        self.decoder_in = nn.Linear(D, rev[0] * side * side)
        self.decoder = nn.Sequential(*dec)
        self.dynamics = nn.Sequential(
            nn.Linear(D + config.action_dim, config.hidden),
            nn.ELU(),
            nn.Linear(config.hidden, config.hidden),
            nn.ELU(),
            nn.Linear(config.hidden, 2 * D),
        )

    # ------------------------------------------------------------------ distributions
    def _gaussian(self, out: torch.Tensor, base: torch.Tensor | None = None) -> Normal:
        mu, raw = out.chunk(2, dim=-1)
        if base is not None:
            mu = base + mu  # the dynamics predict the change of the state
        return Normal(mu, nn.functional.softplus(raw) + self.config.min_std)

    def posterior(self, images: torch.Tensor) -> Normal:
        """``q(s_t; o_t)`` for float images ``(N, 3, H, W)`` in [0, 1] (eq. 3)."""
        return self._gaussian(self.encoder(images))

    def prior(self, state: torch.Tensor, action: torch.Tensor) -> Normal:
        """``p(s_{t+1} | s_t, a_t)`` (eq. 2)."""
        return self._gaussian(self.dynamics(torch.cat([state, action], dim=-1)), base=state)

    def decode(self, state: torch.Tensor) -> torch.Tensor:
        """Mean of ``p(o_t | s_t)``: float images ``(N, 3, H, W)`` in [0, 1]."""
        side = self._side
        h = self.decoder_in(state).view(-1, self.config.channels[-1], side, side)
        return self.decoder(torch.relu(h))

    @torch.no_grad()
    def encode(self, frames: np.ndarray | torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and std ``(N, latent_dim)`` of uint8 frames ``(N, H, W, 3)`` (or one ``(H, W, 3)``)."""
        x = _to_float_images(frames)
        size = self.config.image_size
        if x.shape[-2:] != (size, size):
            raise ValueError(f"the model takes {size}x{size} frames; got {tuple(x.shape[-2:])}.")
        q = self.posterior(x)
        return q.mean.numpy(), q.stddev.numpy()

    @torch.no_grad()
    def predict(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Roll the dynamics means forward: ``state (K, D)``, ``actions (K, H, A)`` -> latents ``(K, H, D)``."""
        out = []
        s = state
        for t in range(actions.shape[1]):
            s = self.prior(s, actions[:, t]).mean
            out.append(s)
        return torch.stack(out, dim=1)

    # ------------------------------------------------------------------ ELBO
    def elbo(self, frames: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """ELBO of eq. 4 per sequence, averaged over the batch, and its terms (per frame).

        ``frames``: float ``(B, T, 3, H, W)`` in [0, 1]; ``actions``: ``(B, T-1, A)``.
        """
        B, T = frames.shape[:2]
        q = self.posterior(frames.reshape(B * T, *frames.shape[2:]))
        mu = q.mean.view(B, T, -1)
        std = q.stddev.view(B, T, -1)
        s = mu + std * torch.randn_like(mu)  # reparameterised samples of q
        recon = self.decode(s.reshape(B * T, -1)).view_as(frames)
        log_lik = Normal(recon, self.config.obs_std).log_prob(frames).sum(dim=(2, 3, 4)).sum(dim=1)
        q1 = Normal(mu[:, 0], std[:, 0])
        kl_init = kl_divergence(q1, Normal(torch.zeros_like(mu[:, 0]), torch.ones_like(std[:, 0]))).sum(-1)
        p_next = self.prior(s[:, :-1], actions)
        kl_dyn = kl_divergence(Normal(mu[:, 1:], std[:, 1:]), p_next).sum(dim=(1, 2))
        elbo = (log_lik - kl_init - kl_dyn).mean()
        terms = {
            "log_lik": float(log_lik.detach().mean()) / T,
            "kl_init": float(kl_init.detach().mean()),
            "kl_dyn": float(kl_dyn.detach().mean()) / max(T - 1, 1),
        }
        return elbo, terms

    # ------------------------------------------------------------------ files
    def save(
        self, path: str | Path, extras: dict[str, torch.Tensor] | None = None, meta: dict[str, str | int | float] | None = None
    ) -> None:
        """Write config, weights, named extra tensors (e.g. instruction images) and plain ``meta``
        values, with no pickled objects (torch's weights-only loader reads it)."""
        for key, value in (meta or {}).items():
            if not isinstance(value, (str, int, float)):
                raise ValueError(f"meta[{key!r}] must be a str, int or float; got {type(value).__name__}.")
        payload = {
            "meta": dict(meta or {}),
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.config).items()},
            "state_dict": {k: v.detach().clone() for k, v in self.state_dict().items()},
            "extras": {k: torch.as_tensor(v).clone() for k, v in (extras or {}).items()},
        }
        torch.save(payload, Path(path))

    @classmethod
    def load(cls, path: str | Path) -> tuple[LatentModel, dict[str, torch.Tensor]]:
        """Read a file written by :meth:`save`: ``(model, extras)`` (``meta`` is in :meth:`load_meta`).
        Raises ValueError for anything else."""
        path = Path(path)
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise
        except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a damaged file
            raise ValueError(f"{path}: not a readable stagegym latent model file ({type(exc).__name__}: {exc}).") from exc
        if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
            raise ValueError(f"{path}: not a stagegym latent model file (no '{FILE_FORMAT}' format tag).")
        if payload.get("version") != FILE_VERSION:
            raise ValueError(f"{path}: latent model file version {payload.get('version')!r}; this code reads {FILE_VERSION}.")
        try:
            raw = dict(payload["config"])
            known = {f.name for f in fields(LatentModelConfig)}
            if set(raw) - known:
                raise ValueError(f"unknown config keys {sorted(set(raw) - known)}")
            raw["channels"] = tuple(raw["channels"])
            model = cls(LatentModelConfig(**raw))
            model.load_state_dict(payload["state_dict"], strict=True)
            extras = dict(payload.get("extras", {}))
            model.meta = dict(payload.get("meta", {}))
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"{path}: damaged stagegym latent model file ({type(exc).__name__}: {exc}).") from exc
        model.eval()
        return model, extras


# ====================================================================== data
def pixel_env(env: gym.Env, size: int = 64, camera: str | None = None) -> StageEnv:
    """A twin of ``env.unwrapped`` that observes ``size`` x ``size`` RGB frames (for data collection)."""
    base = env.unwrapped
    if not isinstance(base, StageEnv):
        raise ValueError(f"the latent agent needs a stagegym env; got {type(base).__name__}.")
    kwargs = {**base.init_kwargs, "obs_mode": "pixels", "depth": False, "width": size, "height": size, "render_mode": None}
    if camera is not None:
        kwargs["camera"] = camera
    return type(base)(**kwargs)


def stage_instructions(dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """The instruction images of the dataset's successful demonstrations, flat: images ``(M, H, W, 3)``
    and the stage each one ends ``(M,)``."""
    ins = instruction_images(dataset)
    sets, stages = ins.images.shape[:2]
    return ins.images.reshape(sets * stages, *ins.images.shape[2:]), np.tile(np.arange(stages, dtype=np.int64), sets)


def train_model(
    model: LatentModel,
    episodes: Iterable[Episode],
    *,
    steps: int,
    batch_size: int = 16,
    seq_len: int = 8,
    lr: float = 1e-3,
    seed: int = 0,
    wall_time_s: float | None = None,
    threads: int | None = 1,
) -> list[float]:
    """Maximise the ELBO on random windows of the episodes' frames (``pixels``) and actions; returns the
    negative ELBO per frame of each step.

    ``threads``: torch intra-op threads while training (restored after; None leaves the setting).
    The convolutions are small: on a shared 2-core CPU one thread was 4x faster than two.
    """
    if threads is None:
        return _train(model, episodes, steps, batch_size, seq_len, lr, seed, wall_time_s)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _train(model, episodes, steps, batch_size, seq_len, lr, seed, wall_time_s)
    finally:
        torch.set_num_threads(before)


def _train(model, episodes, steps, batch_size, seq_len, lr, seed, wall_time_s) -> list[float]:
    usable = [ep for ep in episodes if ep.num_frames >= seq_len]
    if any(ep.pixels is None for ep in usable):
        raise ValueError("the latent model trains on camera frames: record the episodes with pixels=True.")
    if not usable:
        raise ValueError(f"no episode has {seq_len} frames to train on.")
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    lengths = np.array([ep.num_frames - seq_len + 1 for ep in usable], dtype=np.float64)
    p = lengths / lengths.sum()
    losses: list[float] = []
    t0 = time.perf_counter()
    model.train()
    for _ in range(steps):
        idx = rng.choice(len(usable), size=batch_size, p=p)
        frames, acts = [], []
        for i in idx:
            ep = usable[i]
            start = int(rng.integers(0, ep.num_frames - seq_len + 1))
            frames.append(ep.pixels[start : start + seq_len])
            acts.append(ep.actions[start : start + seq_len - 1])
        x = _to_float_images(np.stack(frames)).view(batch_size, seq_len, 3, *frames[0].shape[1:3])
        a = torch.as_tensor(np.stack(acts))
        elbo, _ = model.elbo(x, a)
        loss = -elbo / seq_len
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if wall_time_s is not None and time.perf_counter() - t0 > wall_time_s:
            break
    model.eval()
    return losses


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
