"""The paper's Siamese terminal classifier on frame stacks (torch)."""

from __future__ import annotations

from typing import Any

import numpy as np

from stagegym.wrappers.features import stack_indices

class SiameseTerminal:
    """The paper's Siamese terminal classifier (Sec. 3.2.2) on stacks of ``stack`` frames at 64x64.

    A shared conv encoder embeds both frames of a pair (unit vectors); a linear head classifies each
    embedding as terminal or not. Loss ``0.6 * CE + 0.4 * contrastive``, the contrastive term
    ``y D^2 + (1 - y) max(0, m - D)^2`` (Hadsell et al.) with ``D`` the embedding distance, ``y = 1``
    for a same-class pair and margin ``m = 0.3``. Pairs are drawn class-balanced (terminal frames are
    rare) with random shifts of up to 4 pixels as augmentation (the paper also augments).
    """

    def __init__(self, stack: int = 3, size: int = 64, dim: int = 32, steps: int = 300, batch: int = 32,
                 lr: float = 1e-3, margin: float = 0.3, weights: tuple[float, float] = (0.6, 0.4), seed: int = 0) -> None:  # fmt: skip
        self.stack, self.size, self.dim, self.steps, self.batch = int(stack), int(size), int(dim), int(steps), int(batch)
        self.lr, self.margin, self.weights, self.seed = float(lr), float(margin), (float(weights[0]), float(weights[1])), int(seed)
        self._net = None
        self.losses: list[float] = []

    def config(self) -> dict[str, Any]:
        return {"stack": self.stack, "size": self.size, "dim": self.dim, "steps": self.steps, "batch": self.batch,
                "lr": self.lr, "margin": self.margin, "weights": list(self.weights), "seed": self.seed}  # fmt: skip

    def _build(self):
        import torch
        from torch import nn

        from stagegym.wrappers.features.tcn import conv_encoder

        class Net(nn.Module):
            def __init__(self, c: int, d: int) -> None:
                super().__init__()
                self.encoder = conv_encoder(c, d)
                self.head = nn.Linear(d, 2)

            def embed(self, x):
                return nn.functional.normalize(self.encoder(x), dim=1)

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self._net = Net(3 * self.stack, self.dim)
        return self._net

    def _prep(self, frames: np.ndarray):
        from stagegym.wrappers.features.tcn import frames_to_tensor

        return frames_to_tensor(frames, self.size)

    def fit(self, pixels: np.ndarray, terminal: np.ndarray, episodes: np.ndarray) -> SiameseTerminal:
        import torch
        import torch.nn.functional as F

        terminal = np.asarray(terminal, dtype=bool)
        pos, neg = np.flatnonzero(terminal), np.flatnonzero(~terminal)
        if len(pos) == 0 or len(neg) == 0:
            raise ValueError("the Siamese terminal classifier needs terminal and non-terminal frames; add successful demonstrations.")
        frames = self._prep(pixels)
        index = torch.as_tensor(stack_indices(episodes, self.stack))
        rng = np.random.default_rng(self.seed)
        net = self._build().train()
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        w_ce, w_c = self.weights
        half = self.batch // 2
        self.losses = []
        for _ in range(self.steps):
            a = np.r_[rng.choice(pos, half), rng.choice(neg, self.batch - half)]
            same = rng.random(self.batch) < 0.5
            a_pos = terminal[a]
            b = np.where(same == a_pos, rng.choice(pos, self.batch), rng.choice(neg, self.batch))
            x1 = self._augment(frames[index[torch.as_tensor(a)]], rng)
            x2 = self._augment(frames[index[torch.as_tensor(b)]], rng)
            e1, e2 = net.embed(x1), net.embed(x2)
            logits = net.head(torch.cat([e1, e2]))
            labels = torch.as_tensor(np.r_[terminal[a], terminal[b]].astype(np.int64))
            ce = F.cross_entropy(logits, labels)
            dist = (e1 - e2).pow(2).sum(1).add(1e-12).sqrt()
            y = torch.as_tensor((terminal[a] == terminal[b]).astype(np.float32))
            contrastive = (y * dist.pow(2) + (1 - y) * torch.relu(self.margin - dist).pow(2)).mean()
            loss = w_ce * ce + w_c * contrastive
            opt.zero_grad()
            loss.backward()
            opt.step()
            self.losses.append(float(loss.detach()))
        net.eval()
        return self

    def _augment(self, stacks, rng: np.random.Generator, pad: int = 4):
        """Random shift of up to ``pad`` pixels (the same for all frames of a stack); (B, d, 3, S, S) -> (B, 3d, S, S)."""
        import torch.nn.functional as F

        b = stacks.shape[0]
        x = stacks.reshape(b, -1, self.size, self.size)
        padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
        dy, dx = rng.integers(0, 2 * pad + 1, size=2)
        return padded[:, :, dy : dy + self.size, dx : dx + self.size]

    def predict_proba(self, stacks: np.ndarray) -> np.ndarray:
        """``(B, 2)`` probabilities for uint8 stacks ``(B, stack, H, W, 3)``."""
        import torch

        if self._net is None:
            raise RuntimeError("SiameseTerminal used before fit or load")
        b = stacks.shape[0]
        with torch.inference_mode():
            x = self._prep(stacks.reshape(b * self.stack, *stacks.shape[2:])).reshape(b, -1, self.size, self.size)
            return self._net.head(self._net.embed(x)).softmax(1).numpy().astype(np.float64)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: v.detach().numpy() for k, v in self._net.state_dict().items()} if self._net is not None else {}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        import torch

        net = self._build()
        net.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in arrays.items()})
        net.eval()
