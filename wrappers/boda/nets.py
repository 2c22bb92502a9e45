"""BODA's three torch networks and their image handling.

* :class:`StageNet` — the stage classifiers ``C_0 .. C_{S-1}``: one small CNN with one sigmoid head per
  stage, ``C_s(o)`` = "stage ``s`` looks done in ``o``".
* :class:`ActionNet` — Siamese network I: one CNN (shared weights for observations and instruction
  images) to a unit embedding; same stage end close, different far.
* :class:`ChangeNet` — Siamese network II: the change encoder ``N`` (``N_I`` and ``N_O`` share its
  weights) reads the workspace crops of a stage's start and end images and their difference, stacked
  as 9 channels, and embeds the change; the comparator reads two change embeddings and says whether they are the same.
  With ``grip > 0`` the embedding also reads the gripper's terms at the start and the end and their change
  (:attr:`~stagegym.wrappers.boda.config.BODAConfig.grip`), in centimetres (:data:`GRIP_SCALE`).

All take uint8 ``(N, H, W, 3)`` frames; :func:`to_tensor` turns them into floats once.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn


def to_tensor(frames: np.ndarray) -> torch.Tensor:
    """uint8 ``(N, H, W, 3)`` -> float ``(N, 3, H, W)`` in [0, 1]."""
    return torch.as_tensor(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)


def crop_rows(height: int, crop_top: float) -> int:
    """First image row the environment-change module sees."""
    return int(round(height * crop_top))


def conv_trunk(in_channels: int) -> nn.Sequential:
    """Three stride-2 3x3 convs and a 4x4 pool: ~2 M multiply-adds at 64x64, seconds to train on a CPU."""
    return nn.Sequential(
        nn.Conv2d(in_channels, 16, 3, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
        nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
        nn.AdaptiveAvgPool2d(4), nn.Flatten(),
    )  # fmt: skip


class StageNet(nn.Module):
    """``C_s`` for every stage: logits ``(N, S)``. With ``state_dim > 0`` it also reads the arm's own state terms,
    standardised by the training frames' mean and spread (buffers saved with the weights) and embedded by one
    layer beside the image's features."""

    def __init__(self, stages: int, state_dim: int = 0) -> None:
        super().__init__()
        self.state_dim = int(state_dim)
        self.trunk = conv_trunk(3)
        extra = 0
        if self.state_dim:
            self.register_buffer("state_mean", torch.zeros(self.state_dim))
            self.register_buffer("state_std", torch.ones(self.state_dim))
            self.state = nn.Sequential(nn.Linear(self.state_dim, 64), nn.ReLU())
            extra = 64
        self.head = nn.Sequential(nn.Linear(32 * 16 + extra, 64), nn.ReLU(), nn.Linear(64, stages))

    def forward(self, x: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        z = self.trunk(x)
        if self.state_dim:
            if state is None:
                raise ValueError(f"these stage classifiers also read {self.state_dim} state terms of the arm; pass them")
            z = torch.cat([z, self.state((state - self.state_mean) / self.state_std)], dim=1)
        return self.head(z)


class ActionNet(nn.Module):
    """Siamese network I: unit embeddings ``(N, dim)`` of whole frames."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.trunk = conv_trunk(3)
        self.head = nn.Linear(32 * 16, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(self.head(self.trunk(x)), dim=1)


#: the gripper terms (metres) enter the change encoder in centimetres: a jaw pressing on an object is a few mm
GRIP_SCALE = 100.0


class ChangeNet(nn.Module):
    """Siamese network II: ``embed(start, end[, grip_start, grip_end])`` -> unit change embedding;
    ``compare(c1, c2)`` -> logit."""

    def __init__(self, dim: int, grip: int = 0) -> None:
        super().__init__()
        self.grip = int(grip)
        self.trunk = conv_trunk(9)
        self.head = nn.Linear(32 * 16 + 3 * self.grip, dim)
        self.comparator = nn.Sequential(nn.Linear(2 * dim, 32), nn.ReLU(), nn.Linear(32, 1))

    def embed(self, start: torch.Tensor, end: torch.Tensor, grip_start: torch.Tensor | None = None,
              grip_end: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
        x = self.trunk(torch.cat([start, end, end - start], dim=1))
        if self.grip:
            if grip_start is None or grip_end is None:
                raise ValueError(f"this change network also reads {self.grip} gripper terms at the stage's start and end; pass them")
            gs, ge = grip_start * GRIP_SCALE, grip_end * GRIP_SCALE
            x = torch.cat([x, gs, ge, ge - gs], dim=1)
        return nn.functional.normalize(self.head(x), dim=1)

    def compare(self, c1: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
        return self.comparator(torch.cat([(c1 - c2).abs(), c1 * c2], dim=1)).squeeze(1)


def contrastive(e1: torch.Tensor, e2: torch.Tensor, same: torch.Tensor, margin: float) -> torch.Tensor:
    """Hadsell et al.'s loss ``y D^2 + (1 - y) max(0, m - D)^2`` on embedding distances ``D``."""
    d = (e1 - e2).pow(2).sum(1).add(1e-12).sqrt()
    return (same * d.pow(2) + (1 - same) * torch.relu(margin - d).pow(2)).mean()


def shift(x: torch.Tensor, rng: np.random.Generator, pad: int = 3) -> torch.Tensor:
    """The same random shift of up to ``pad`` pixels for a whole batch (augmentation)."""
    h, w = x.shape[-2:]
    padded = nn.functional.pad(x, (pad, pad, pad, pad), mode="replicate")
    dy, dx = rng.integers(0, 2 * pad + 1, size=2)
    return padded[..., dy : dy + h, dx : dx + w]


def train(net: nn.Module, step: Callable[[np.random.Generator], torch.Tensor], steps: int, lr: float, seed: int,
          max_seconds: float | None) -> list[float]:  # fmt: skip
    """Adam on ``step(rng) -> loss`` for ``steps`` steps (or ``max_seconds``); the losses."""
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    net.train()
    losses: list[float] = []
    t0 = time.perf_counter()
    for _ in range(steps):
        loss = step(rng)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            break
    net.eval()
    return losses


def seeded(seed: int, build: Callable[[], nn.Module]) -> nn.Module:
    """``build()`` with torch's generator seeded, leaving the global generator as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def weights(net: nn.Module, prefix: str) -> dict[str, np.ndarray]:
    return {f"{prefix}{k}": v.detach().numpy().copy() for k, v in net.state_dict().items()}


def load_weights(net: nn.Module, arrays: dict[str, np.ndarray], prefix: str) -> None:
    """Strict load of the ``prefix`` tensors (a missing, extra or misshapen one raises)."""
    own = {k.removeprefix(prefix): torch.as_tensor(np.asarray(v)) for k, v in arrays.items() if k.startswith(prefix)}
    net.load_state_dict(own, strict=True)
    net.eval()
