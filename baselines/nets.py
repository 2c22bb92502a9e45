"""Small torch networks and a supervised training loop shared by the imitation baselines."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def mlp(inp: int, out: int, hidden: tuple[int, ...] = (256, 256)) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(inp, h), nn.ReLU()]
        inp = h
    layers.append(nn.Linear(inp, out))
    return nn.Sequential(*layers)


class Normalizer(nn.Module):
    """Standardises inputs with statistics of the training set (kept in the state dict)."""

    def __init__(self, x: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(x.mean(axis=0), dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(x.std(axis=0) + 1e-6, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class Regressor(nn.Module):
    """Normalised-input MLP with a tanh output in [-1, 1] (the action range of every stagegym env)."""

    def __init__(self, x: np.ndarray, out: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.norm = Normalizer(x)
        self.net = mlp(x.shape[1], out, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(self.norm(x)))

    @torch.no_grad()
    def predict(self, x: np.ndarray) -> np.ndarray:
        single = x.ndim == 1
        y = self(torch.as_tensor(np.atleast_2d(x), dtype=torch.float32)).numpy()
        return y[0] if single else y


def fit_regressor(
    x: np.ndarray, y: np.ndarray, *, epochs: int = 60, batch: int = 256, lr: float = 1e-3, seed: int = 0, hidden=(256, 256)
) -> tuple[Regressor, list[float]]:
    """Fit ``y ~ f(x)`` with MSE; returns the model and the mean loss of each epoch."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = Regressor(x, y.shape[1], hidden)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    xt, yt = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    losses = []
    for _ in range(epochs):
        order = torch.as_tensor(rng.permutation(len(x)))
        total = 0.0
        for i in range(0, len(x), batch):
            idx = order[i : i + batch]
            loss = ((model(xt[idx]) - yt[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        losses.append(total / len(x))
    model.eval()
    return model, losses
