"""The cross-entropy method over open-loop action sequences, shared by the sim and latent planners."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from stagegym.baselines.planning.config import CEMConfig


@dataclass
class SearchResult:
    """One CEM search: the actions to execute now, the best sequence and its score, the final mean,
    the best score after each round, and the warm start (mean and best, shifted) for the next search."""

    actions: np.ndarray
    best: np.ndarray
    best_score: float
    mean: np.ndarray
    scores_per_iteration: list[float]
    next_mean: np.ndarray
    next_best: np.ndarray


def to_actions(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Clip to the action bounds and round to float32 (what a policy returns), kept as float64, so
    that the actions executed are exactly the ones scored."""
    return np.clip(x, low, high).astype(np.float32).astype(np.float64)


def sample_sequences(
    mean: np.ndarray, std: np.ndarray, n: int, rng: np.random.Generator, rho: float, low: np.ndarray, high: np.ndarray
) -> np.ndarray:
    """``n`` sequences ``mean + std * eps`` with AR(1) noise of coefficient ``rho`` along time (unit variance)."""
    horizon, dim = mean.shape
    eps = rng.standard_normal((n, horizon, dim))
    if rho > 0:
        scale = math.sqrt(1.0 - rho * rho)
        for t in range(1, horizon):
            eps[:, t] = rho * eps[:, t - 1] + scale * eps[:, t]
    return to_actions(mean + std * eps, low, high)


def cem_search(
    score: Callable[[np.ndarray], np.ndarray],
    mean: np.ndarray,
    cfg: CEMConfig,
    rng: np.random.Generator,
    low: np.ndarray,
    high: np.ndarray,
    prev_best: np.ndarray | None = None,
    hold_dims: Sequence[int] = (),
) -> SearchResult:
    """The cross-entropy method over action sequences ``(horizon, dim)``, shared by the sim and latent planners.

    ``hold_dims``: the absolute action dimensions (for ``cfg.warm_pad == "hold"``).
    ``score`` maps a batch ``(K, horizon, dim)`` to scores ``(K,)`` (higher is better). Each round
    scores the population: the current mean itself, on the first round the previous best
    sequence shifted (``prev_best``), and samples around the mean. The elites are the best of
    this round together with the ``keep_elites`` best of the previous one; the result is the best
    sequence of all rounds. Ties keep the earlier candidate (a stable sort), so the result is a
    function of the scores and the generator alone.
    """
    H, A = mean.shape
    std = np.full((H, A), cfg.init_std)
    pool_x = np.zeros((0, H, A))
    pool_s = np.zeros(0)
    per_iter: list[float] = []
    best_x, best_s = to_actions(mean, low, high), -np.inf
    for it in range(cfg.iterations):
        cand = sample_sequences(mean, std, cfg.population, rng, cfg.noise_correlation, low, high)
        cand[0] = to_actions(mean, low, high)
        if it == 0 and prev_best is not None and cfg.population > 1:
            cand[1] = prev_best
        scores = np.asarray(score(cand), dtype=np.float64)
        if scores.shape != (cfg.population,):
            raise ValueError(f"a CEM score function must return shape ({cfg.population},); got {scores.shape}.")
        all_x = np.concatenate([pool_x, cand])
        all_s = np.concatenate([pool_s, scores])
        order = np.argsort(-all_s, kind="stable")
        elites = all_x[order[: cfg.elites]]
        pool_x, pool_s = all_x[order[: cfg.keep_elites]], all_s[order[: cfg.keep_elites]]
        if float(all_s[order[0]]) > best_s:  # the best over all rounds, whatever keep_elites is
            best_x, best_s = all_x[order[0]], float(all_s[order[0]])
        per_iter.append(best_s)
        m = cfg.momentum
        mean = m * mean + (1 - m) * elites.mean(axis=0)
        std = np.maximum(m * std + (1 - m) * elites.std(axis=0), cfg.min_std)
    chosen = best_x if cfg.execute == "best" else to_actions(mean, low, high)
    k = cfg.replan_every

    def shift(x: np.ndarray) -> np.ndarray:
        if cfg.warm_pad == "repeat":
            tail = np.repeat(x[-1:], k, axis=0)
        else:
            tail = np.zeros((k, A))
            if cfg.warm_pad == "hold" and len(hold_dims):
                tail[:, list(hold_dims)] = x[-1, list(hold_dims)]
        return np.concatenate([x[k:], tail])

    return SearchResult(chosen[:k].copy(), best_x, best_s, mean, per_iter, shift(mean), to_actions(shift(best_x), low, high))
