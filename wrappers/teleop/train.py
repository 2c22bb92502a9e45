"""Training teleop-replay from demonstrations: the DCAE on the frames, then the TDNN on windows of
``[image features, motor signals]`` rows (the cloth-folding paper's two-step training, MSE with Adam)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from stagegym.wrappers.teleop.config import MOTORS, TeleopConfig
from stagegym.wrappers.teleop.nets import DCAE, TDNN, TDNNEnsemble


@dataclass
class Sequences:
    """The demonstrations as the networks see them: frames ``(N, size, size, 3)`` uint8, motor signals
    ``(N, 14)`` and each frame's episode and progress (``t / T``), episodes one after another."""

    frames: np.ndarray
    motors: np.ndarray
    episode: np.ndarray
    progress: np.ndarray

    def spans(self) -> list[slice]:
        """Each episode's rows."""
        cuts = np.flatnonzero(np.diff(self.episode)) + 1
        bounds = [0, *cuts.tolist(), len(self.episode)]
        return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def resize(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 frames ``(N, H, W, 3)`` at ``size x size`` (area-averaged; unchanged when already that size)."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"teleop-replay reads uint8 RGB frames (N, H, W, 3); got {frames.dtype} {frames.shape}.")
    if frames.shape[1:3] == (size, size):
        return frames
    t = torch.as_tensor(frames).permute(0, 3, 1, 2).float()
    out = torch.nn.functional.interpolate(t, size=(size, size), mode="area")
    return out.round().clamp(0, 255).byte().permute(0, 2, 3, 1).numpy()


def sequences(dataset, config: TeleopConfig) -> Sequences:
    """The successful expert episodes of ``dataset`` (frames and the state's first 14 terms)."""
    experts = dataset.expert()
    if not experts.episodes:
        raise ValueError(
            f"teleop-replay learns from successful demonstrations; the dataset has none ({dataset.summary()}). "
            "Record some with `stagegym demos collect stagegym/ClothFold-v0 --episodes 30`."
        )
    for ep in experts:
        if ep.pixels is None or ep.state is None or ep.state.shape[1] < MOTORS:
            raise ValueError("teleop-replay needs camera frames and state observations (the 14 motor signals first) in every demonstration.")
    return Sequences(
        frames=np.concatenate([resize(ep.pixels, config.size) for ep in experts]),
        motors=np.concatenate([ep.state[:, :MOTORS] for ep in experts]).astype(np.float32),
        episode=np.concatenate([np.full(ep.num_frames, i, dtype=np.int64) for i, ep in enumerate(experts)]),
        progress=np.concatenate([ep.progress for ep in experts]).astype(np.float32),
    )


def to_tensor(frames: np.ndarray) -> torch.Tensor:
    """uint8 ``(N, H, W, 3)`` to float ``(N, 3, H, W)`` in [0, 1]."""
    return torch.as_tensor(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0


def jitter(images: torch.Tensor, share: float, gen: torch.Generator) -> torch.Tensor:
    """Permute the colour channels and change saturation and brightness of a ``share`` of the images."""
    if share <= 0:
        return images
    n = images.shape[0]
    pick = torch.rand(n, generator=gen) < share
    if not pick.any():
        return images
    out = images.clone()
    sel = out[pick]
    perms = torch.stack([torch.randperm(3, generator=gen) for _ in range(len(sel))])
    sel = torch.gather(sel, 1, perms[:, :, None, None].expand_as(sel))
    grey = sel.mean(dim=1, keepdim=True)
    sat = torch.rand(len(sel), 1, 1, 1, generator=gen) * 1.2
    bright = 0.8 + 0.4 * torch.rand(len(sel), 1, 1, 1, generator=gen)
    out[pick] = ((grey + (sel - grey) * sat) * bright).clamp(0, 1)
    return out


def optimise(net: torch.nn.Module, config: TeleopConfig, beta1: float, steps: int, loss_of: Callable[[], torch.Tensor]) -> list[float]:
    """``steps`` Adam steps on ``loss_of()`` (a fresh mini-batch each call), within ``config.max_seconds``;
    returns each step's loss and leaves ``net`` in eval mode."""
    opt = torch.optim.Adam(net.parameters(), lr=config.lr, betas=(beta1, 0.999))
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps, 1)) if config.lr_schedule == "cosine" else None
    losses: list[float] = []
    t0 = time.perf_counter()
    net.train()
    for _ in range(steps):
        loss = loss_of()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if schedule is not None:
            schedule.step()
        losses.append(loss.item())
        if config.max_seconds is not None and time.perf_counter() - t0 > config.max_seconds:
            break
    net.eval()
    return losses


def train_dcae(config: TeleopConfig, frames: np.ndarray) -> tuple[DCAE, list[float]]:
    """Fit the DCAE to reconstruct the frames (colour-jittered copies too); returns it in eval mode."""
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    net = DCAE(config)
    images = to_tensor(frames)

    def loss_of() -> torch.Tensor:
        idx = torch.randint(len(images), (min(config.dcae_batch, len(images)),), generator=gen)
        batch = jitter(images[idx], config.colour_jitter, gen)
        if len(batch) < 2:
            batch = batch.repeat(2, 1, 1, 1)  # batch norm needs two samples
        return ((net(batch) - batch) ** 2).mean()

    return net, optimise(net, config, config.dcae_beta1, config.dcae_steps, loss_of)


@torch.no_grad()
def encode(net: DCAE, frames: np.ndarray, share: float = 0.0, seed: int = 0, batch: int = 256) -> np.ndarray:
    """Image features ``(N, features)`` of uint8 frames (``share`` of them colour-jittered first)."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for i in range(0, len(frames), batch):
        images = jitter(to_tensor(frames[i : i + batch]), share, gen)
        out.append(net.encode(images).numpy())
    return np.concatenate(out).astype(np.float32) if out else np.zeros((0, net.to_features[-1][0].out_features), np.float32)


def windows(rows: np.ndarray, spans: list[slice], config: TeleopConfig) -> np.ndarray:
    """Every window ``(M, window, row)`` of the subsampled sequences (``stride`` offsets each), the first
    steps padded with copies of the first row, as online generation starts from a full window of the reset frame.
    With a ``horizon`` H the front gets ``window - H`` copies and the end ``H - 1`` copies of the last row (the
    robot rests at home), so there is one window per step, as with H = 1, each step's future rows following it."""
    w, h, out = config.window, config.horizon, []
    for span in spans:
        seq = rows[span]
        for offset in range(min(config.stride, len(seq))):
            sub = seq[offset :: config.stride]
            padded = np.concatenate([np.repeat(sub[:1], w - h, axis=0), sub, np.repeat(sub[-1:], h - 1, axis=0)])
            out.append(np.lib.stride_tricks.sliding_window_view(padded, w, axis=0).transpose(0, 2, 1))
    return np.concatenate(out).astype(np.float32)


def copied_forward(windows_: torch.Tensor, horizon: int = 1) -> torch.Tensor:
    """The TDNN's input for ``windows_``: the newest ``horizon`` rows (the future) replaced by copies of the row
    before them (the copied motion)."""
    inp = windows_.clone()
    inp[:, -horizon:] = windows_[:, -horizon - 1 : -horizon]
    return inp


def train_tdnn(config: TeleopConfig, versions: list[np.ndarray], weights: np.ndarray | None = None) -> tuple[torch.nn.Module, list[float]]:
    """Fit the TDNN on windows (``versions``: the same windows from differently jittered frames, one picked
    per sample): reconstruct the window from its copied-forward input plus noise, newest row weighted up.
    ``weights`` (one per window, >= 0): windows are drawn in proportion to them (None: uniformly), so a
    window of weight 0 (a demonstrated mistake to recover from, not to imitate) is never a target.
    With ``config.ensemble > 1`` each member is fitted the same way from its own seed; the losses returned
    are the members' mean per step."""
    data = torch.as_tensor(np.stack(versions))  # (V, M, window, row)
    count = data.shape[1]
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (count,) or not np.isfinite(weights).all() or (weights < 0).any() or weights.sum() <= 0:
            raise ValueError(f"teleop-replay: window weights must be {count} finite values >= 0, not all 0; got shape {weights.shape}.")
        draw = torch.as_tensor(weights / weights.sum())
    n = max(min(config.tdnn_batch, count), 2)
    members, runs = [], []
    for k in range(config.ensemble):
        seed = config.seed + 1 + 1000 * k
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed)
        net = TDNN(config)

        def loss_of(net=net, gen=gen) -> torch.Tensor:
            idx = torch.randint(count, (n,), generator=gen) if weights is None else torch.multinomial(draw, n, replacement=True, generator=gen)
            ver = torch.randint(data.shape[0], (n,), generator=gen)
            target = data[ver, idx]
            inp = copied_forward(target, config.horizon) + config.input_noise * torch.randn(target.shape, generator=gen)
            err = (net(inp) - target) ** 2
            return err.mean() + config.next_weight * err[:, -config.horizon :].mean()

        runs.append(optimise(net, config, config.tdnn_beta1, config.tdnn_steps, loss_of))
        members.append(net)
    if config.ensemble == 1:
        return members[0], runs[0]
    steps = min(len(r) for r in runs)
    return TDNNEnsemble(config, members).eval(), [float(np.mean([r[i] for r in runs])) for i in range(steps)]


__all__ = ["Sequences", "copied_forward", "encode", "jitter", "optimise", "resize", "sequences", "to_tensor", "train_dcae", "train_tdnn", "windows"]
