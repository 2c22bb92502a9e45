"""Time-contrastive features (TCN, Sermanet et al. 2017), trained from scratch (the paper's "TCR").

Input ``x_t`` is a stack of the last ``d = 5`` RGB frames at 64x64 (the paper's sizes), so the
embedding sees motion. Training samples triplets within one episode: an anchor stack ``x_i``, a
positive from the window ``[i - L, i + L]`` and a negative from outside it, and minimises the triplet
loss ``max(0, |f(x_a) - f(x_p)|^2 - |f(x_a) - f(x_n)|^2 + alpha)`` on L2-normalised embeddings,
so frames close in time embed close and frames far apart embed far. No labels are used, which is
why the paper found TCR to overfit the training season: it learns what changes over time, whatever
it is.

This module holds stagegym's one TCN: the encoder (:func:`conv_encoder`, also the Siamese stage net's
backbone), the triplet sampler (:func:`sample_triplets`) and the training loop (:meth:`TCNFeature.fit`);
the TCN reward (:mod:`stagegym.wrappers.tcn`) embeds single frames with a ``stack=1`` TCNFeature.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from stagegym.wrappers.features import Feature, Obs, stack_indices


def conv_encoder(in_channels: int, dim: int):
    """A small conv net (three stride-2 3x3 convs, ~4 M multiply-adds per 5-frame 64x64 stack): it trains
    in seconds on one CPU core, which the paper's sizes allow."""
    from torch import nn

    return nn.Sequential(
        nn.Conv2d(in_channels, 16, 3, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
        nn.AdaptiveAvgPool2d(4), nn.Flatten(),
        nn.Linear(32 * 16, dim),
    )  # fmt: skip


def sample_triplets(
    episodes: np.ndarray, n: int, window: int, rng: np.random.Generator, *, cross_episode: float = 0.0
) -> np.ndarray:
    """``(n, 3)`` frame indices (anchor, positive, negative); anchor and negative from the same episode.

    The positive is within ``window`` steps of the anchor (not the anchor itself), the negative more
    than ``window`` steps away. Episodes shorter than ``2 * window + 2`` frames cannot give both and
    are skipped.

    ``cross_episode`` is the share of positives taken instead from *another* episode, at the frame
    nearest the anchor's progress ``t / (length - 1)``: with objects placed at random in every episode,
    demonstrations play the role of the views of multi-view TCN, so the embedding keeps what the
    task's progress looks like and drops the layout. With one usable episode it has no effect.
    """
    if not 0.0 <= cross_episode <= 1.0:
        raise ValueError(f"cross_episode must be a share in [0, 1], got {cross_episode}")
    episodes = np.asarray(episodes)
    new = np.r_[True, episodes[1:] != episodes[:-1]]
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:], len(episodes)]
    ok = (ends - starts) >= 2 * window + 2
    if not ok.any():
        raise ValueError(
            f"TCN needs episodes of at least {2 * window + 2} frames for window L={window}; "
            f"the longest has {int((ends - starts).max())}: lower `window` or record longer episodes."
        )
    starts, ends = starts[ok], ends[ok]
    out = np.empty((n, 3), dtype=np.int64)
    e = rng.integers(len(starts), size=n)
    for j in range(n):
        lo, hi = starts[e[j]], ends[e[j]]
        a = int(rng.integers(lo, hi))
        far = np.r_[np.arange(lo, max(lo, a - window)), np.arange(min(hi, a + window + 1), hi)]
        if len(far) == 0:  # anchor in the middle of a short episode: take the farthest frame
            far = np.array([lo if a - lo > hi - 1 - a else hi - 1])
        if len(starts) > 1 and cross_episode > 0 and rng.random() < cross_episode:
            other = int(rng.choice(np.delete(np.arange(len(starts)), e[j])))
            olo, ohi = starts[other], ends[other]
            progress = (a - lo) / (hi - 1 - lo)
            p = int(olo + round(progress * (ohi - 1 - olo)))
        else:
            pos = [p for p in range(max(lo, a - window), min(hi, a + window + 1)) if p != a]
            p = pos[int(rng.integers(len(pos)))]
        out[j] = (a, p, int(far[int(rng.integers(len(far)))]))
    return out


def frames_to_tensor(frames: np.ndarray, size: int):
    """uint8 (N, H, W, 3) -> float tensor (N, 3, size, size) in [0, 1], resized if needed."""
    import torch
    import torch.nn.functional as F

    x = torch.as_tensor(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=x.shape[-1] > size)
    return x


class TCNFeature(Feature):
    """Time-contrastive embedding of stacks of the last ``stack`` frames.

    Args:
        stack: frames per input (d; the paper: 5).
        size: frames are resized to ``size x size`` (the paper: 64).
        dim: embedding size.
        window: positive window L (steps either side of the anchor).
        cross_episode: share of positives taken from another episode at the same progress
            (:func:`sample_triplets`; 0, the paper's single-view TCN).
        margin: triplet margin alpha (embeddings are unit vectors, so distances are in [0, 2]).
        steps: optimiser steps; batch: triplets per step; lr: Adam learning rate; seed: init and sampling.
        max_seconds: stop training after this long (a guard for slow machines; None: no limit).
    """

    name: ClassVar[str] = "tcn"
    trainable: ClassVar[bool] = True

    def __init__(
        self,
        stack: int = 5,
        size: int = 64,
        dim: int = 32,
        window: int = 3,
        cross_episode: float = 0.0,
        margin: float = 0.2,
        steps: int = 300,
        batch: int = 32,
        lr: float = 1e-3,
        seed: int = 0,
        max_seconds: float | None = None,
    ) -> None:
        # upper bounds too: a model file's settings build the network before its weights are checked
        if not (1 <= stack <= 32 and 16 <= size <= 512 and 2 <= dim <= 4096) or window < 1 or margin < 0 or not 0.0 <= cross_episode <= 1.0:
            raise ValueError(
                f"bad TCN settings: stack={stack}, size={size}, dim={dim}, window={window}, margin={margin}, "
                f"cross_episode={cross_episode} (need stack in 1-32, size in 16-512, dim in 2-4096, window >= 1, margin >= 0, "
                "cross_episode in [0, 1])"
            )
        self.stack = int(stack)
        self.size = int(size)
        self.out_dim = int(dim)
        self.window = int(window)
        self.cross_episode = float(cross_episode)
        self.margin = float(margin)
        self.steps = int(steps)
        self.batch = int(batch)
        self.lr = float(lr)
        self.seed = int(seed)
        self.max_seconds = max_seconds
        self.batch_size = 128
        self._net = None
        self.losses: list[float] = []

    def config(self) -> dict[str, Any]:
        return {
            "stack": self.stack, "size": self.size, "dim": self.out_dim, "window": self.window,
            "cross_episode": self.cross_episode, "margin": self.margin,
            "steps": self.steps, "batch": self.batch, "lr": self.lr, "seed": self.seed, "max_seconds": self.max_seconds,
        }  # fmt: skip

    @property
    def dim(self) -> int:
        return self.out_dim

    def _build(self):
        import torch

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self._net = conv_encoder(3 * self.stack, self.out_dim)
        return self._net

    def _prep(self, frames: np.ndarray):
        return frames_to_tensor(frames, self.size)

    def _embed(self, stacks):
        """float (B, d, 3, S, S) -> unit vectors (B, dim)."""
        import torch.nn.functional as F

        b = stacks.shape[0]
        return F.normalize(self._net(stacks.reshape(b, -1, self.size, self.size)), dim=1)

    def fit(self, obs: Obs, labels: np.ndarray | None = None, episodes: np.ndarray | None = None) -> TCNFeature:
        import torch

        del labels  # time-contrastive: no labels
        self.check_obs(obs)
        frames = self._prep(np.asarray(obs["pixels"]))
        episodes = np.zeros(len(frames), dtype=np.int64) if episodes is None else np.asarray(episodes)
        index = torch.as_tensor(stack_indices(episodes, self.stack))
        rng = np.random.default_rng(self.seed)
        net = self._build()
        net.train()
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        t0 = time.perf_counter()
        self.losses = []
        for _ in range(self.steps):
            trip = torch.as_tensor(sample_triplets(episodes, self.batch, self.window, rng, cross_episode=self.cross_episode))
            x = frames[index[trip.reshape(-1)]]  # (3B, d, 3, S, S)
            emb = self._embed(x).reshape(self.batch, 3, -1)
            a, p, n = emb[:, 0], emb[:, 1], emb[:, 2]
            loss = torch.relu((a - p).pow(2).sum(1) - (a - n).pow(2).sum(1) + self.margin).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            self.losses.append(float(loss.detach()))
            if self.max_seconds is not None and time.perf_counter() - t0 > self.max_seconds:
                break
        net.eval()
        return self

    def transform(self, obs: Obs) -> np.ndarray:
        import torch

        if self._net is None:
            raise RuntimeError("TCNFeature.transform before fit (or load): the embedding is learned.")
        self.check_obs(obs)
        px = np.asarray(obs["pixels"])
        if px.ndim == 4 and self.stack == 1:
            px = px[:, None]
        if px.ndim != 5 or px.shape[1] != self.stack:
            raise ValueError(f"TCN expects stacks of shape (N, {self.stack}, H, W, 3), got {px.shape}")
        n = px.shape[0]
        with torch.inference_mode():
            x = self._prep(px.reshape(n * self.stack, *px.shape[2:])).reshape(n, self.stack, 3, self.size, self.size)
            return self._embed(x).numpy().astype(np.float32)

    def arrays(self) -> dict[str, np.ndarray]:
        if self._net is None:
            return {}
        return {f"net.{k}": v.detach().cpu().numpy() for k, v in self._net.state_dict().items()}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        import torch

        if not arrays:
            return
        net = self._build()
        state = {k.removeprefix("net."): torch.as_tensor(np.asarray(v)) for k, v in arrays.items() if k.startswith("net.")}
        try:
            net.load_state_dict(state)
        except RuntimeError as exc:
            raise ValueError(f"TCN weights do not match its config {self.config()}: {exc}") from exc
        net.eval()
