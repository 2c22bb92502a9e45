"""BODA's structured latent variable model (section III.B, eqs. 1-4): its configuration, the torch
module with its ELBO and safe files, and training on recorded episodes. The planner and the agent that
use it are in :mod:`stagegym.baselines.planning.latent`."""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence

from stagegym.data import Dataset, Episode, instruction_images
from stagegym.envs.base import StageEnv

FILE_FORMAT = "stagegym-latent-model"
FILE_VERSION = 1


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
    overrides: dict = {"obs_mode": "pixels", "depth": False, "width": size, "height": size, "render_mode": None}
    if camera is not None:
        overrides["camera"] = camera
    return base.copy(**overrides)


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
