"""Time-contrastive networks (TCN) as an imitation baseline.

A small conv net embeds camera frames so that frames close in time within a demonstration lie close
and frames far apart lie far (triplet loss with a positive window and a margin). The reward of a step
is the negative distance of the current frame's embedding to the demonstrations' mean embedding at
the same progress through the episode; an RL agent (PPO on the state observation) maximises it.
"""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from stagegym.contracts import Agent, Budget, EnvFactory, Policy
from stagegym.baselines.demos import Demos, collect_expert_demos


class FrameEncoder(nn.Module):
    """64x64 RGB -> L2-normalised embedding."""

    def __init__(self, dim: int = 32) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten(),
            nn.Linear(32 * 16, dim),
        )  # fmt: skip

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.permute(0, 3, 1, 2).float() / 255.0
        return nn.functional.normalize(self.conv(x), dim=1)

    @torch.no_grad()
    def embed(self, frames: np.ndarray, batch: int = 256) -> np.ndarray:
        out = [self(torch.as_tensor(frames[i : i + batch])).numpy() for i in range(0, len(frames), batch)]
        return np.concatenate(out)


def sample_triplets(demos: Demos, n: int, window: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Anchor, positive and negative frame indices.

    The negative comes from the anchor's demonstration, more than ``2 * window`` steps away. The
    positive is, half the time, a frame of the same demonstration within ``window`` steps (the
    time-contrastive signal) and otherwise the frame of *another* demonstration at the same progress:
    with objects placed at random in every episode, demonstrations play the role of the views of
    multi-view TCN, so the embedding keeps what the task's progress looks like and drops the layout.
    """
    anchors, positives, negatives = [], [], []
    starts = np.flatnonzero(demos.t == 0)
    ends = np.r_[starts[1:], len(demos)]
    while len(anchors) < n:
        e = rng.integers(len(starts))
        lo, hi = starts[e], ends[e]
        if hi - lo < 4 * window:
            continue
        a = int(rng.integers(lo, hi))
        far = np.r_[np.arange(lo, max(lo, a - 2 * window)), np.arange(min(hi, a + 2 * window + 1), hi)]
        if len(far) == 0:
            continue
        if len(starts) > 1 and rng.random() < 0.5:
            other = int(rng.choice(np.delete(np.arange(len(starts)), e)))
            olo, ohi = starts[other], ends[other]
            p = int(olo + np.abs(demos.progress[olo:ohi] - demos.progress[a]).argmin())
        else:
            p = int(np.clip(a + rng.integers(-window, window + 1), lo, hi - 1))
            if p == a:
                continue
        anchors.append(a)
        positives.append(p)
        negatives.append(int(rng.choice(far)))
    return np.array(anchors), np.array(positives), np.array(negatives)


def train_tcn(demos: Demos, *, dim: int = 32, window: int = 3, margin: float = 0.2, iters: int = 300, seed: int = 0) -> tuple[FrameEncoder, list[float]]:
    if demos.pixels is None:
        raise ValueError("TCN needs demonstrations with camera frames (collect them with pixels=True).")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = FrameEncoder(dim)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    frames = torch.as_tensor(demos.pixels)
    losses = []
    for _ in range(iters):
        a, p, n = sample_triplets(demos, 64, window, rng)
        za, zp, zn = net(frames[a]), net(frames[p]), net(frames[n])
        loss = torch.relu((za - zp).pow(2).sum(1) - (za - zn).pow(2).sum(1) + margin).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    net.eval()
    return net, losses


class TCNReward(gym.Wrapper):
    """Reward = -|phi(frame_t) - phi_demo(t / T)|: distance to the demonstrations at the same progress.

    ``reference[k]`` is the demos' mean embedding at progress ``k / (K - 1)``; ``horizon`` the
    typical demonstration length in steps. The env's own reward goes to ``info["env_reward"]``.
    """

    def __init__(self, env: gym.Env, encoder: FrameEncoder, reference: np.ndarray, horizon: int) -> None:
        super().__init__(env)
        self.encoder, self.reference, self.horizon = encoder, reference, horizon
        self._t = 0

    def reset(self, **kwargs):
        self._t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        z = self.encoder.embed(self.env.unwrapped.camera_frame()[None])[0]
        k = min(int(round(self._t / self.horizon * (len(self.reference) - 1))), len(self.reference) - 1)
        info = dict(info)
        info["env_reward"] = float(env_reward)
        return obs, -float(np.linalg.norm(z - self.reference[k])), terminated, truncated, info


def progress_reference(encoder: FrameEncoder, demos: Demos, bins: int = 50) -> np.ndarray:
    """Mean embedding of the demonstrations at ``bins`` evenly spaced progress points."""
    z = encoder.embed(demos.pixels)
    which = np.minimum((demos.progress * (bins - 1)).round().astype(int), bins - 1)
    ref = np.stack([z[which == b].mean(axis=0) if np.any(which == b) else np.zeros(z.shape[1]) for b in range(bins)])
    return ref


class TCNAgent(Agent):
    """Learn a TCN embedding from expert demonstrations, then PPO on the TCN reward (state policy)."""

    name = "tcn"

    def __init__(self, episodes: int = 10, iters: int = 300, ppo_kwargs: dict | None = None) -> None:
        super().__init__()
        self.episodes, self.iters = episodes, iters
        self.ppo_kwargs = dict(ppo_kwargs or {})
        self.encoder: FrameEncoder | None = None
        self.reference: np.ndarray | None = None
        self.horizon = 1
        self.rl = None

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        from stagegym.baselines.sb3 import SB3Agent

        t0 = time.perf_counter()

        def pixel_env():
            env = make_env()
            return _PixelsAndState(env)

        demos = collect_expert_demos(pixel_env, self.episodes, seed=200_000 + 1000 * seed, noise=0.1, pixels=True)
        self.encoder, losses = train_tcn(demos, iters=self.iters, seed=seed)
        self.reference = progress_reference(self.encoder, demos)
        self.horizon = int(np.bincount(demos.episode).mean())
        encoder, reference, horizon = self.encoder, self.reference, self.horizon

        def tcn_env():
            return TCNReward(make_env(), encoder, reference, horizon)

        self.rl = SB3Agent("ppo", algo_kwargs=self.ppo_kwargs)
        self.rl.learn(tcn_env, budget=budget, seed=seed, log_dir=log_dir)
        self.stats = {"tcn_final_loss": float(np.mean(losses[-20:])), "train_seconds": time.perf_counter() - t0, **self.rl.stats}

    def policy(self, env: gym.Env) -> Policy:
        if self.rl is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        return self.rl.policy(env)


class _PixelsAndState(gym.ObservationWrapper):
    """Adds the observation camera's frame to a state observation (for collecting TCN demos)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {"state": env.observation_space, "pixels": gym.spaces.Box(0, 255, (env.unwrapped.height, env.unwrapped.width, 3), np.uint8)}
        )

    def observation(self, obs):
        return {"state": obs, "pixels": self.env.unwrapped.camera_frame()}
