"""What every family's scripted expert shares: checking its arguments and seeding its noise."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def expert_args(env: Any, noise: Any, mistake: str | None, mistakes: dict[str, str], seed: int | None) -> tuple[float, np.random.Generator]:
    """Validate ``noise`` (a finite action std >= 0) and ``mistake`` (None or one of ``mistakes``) and make
    the noise generator (``seed=None``: drawn from the env's generator, so a seeded ``reset`` also fixes the
    expert's noise). Returns ``(std, rng)``."""
    env_id = env.task.env_id
    if mistake is not None and mistake not in mistakes:
        raise ValueError(f"{env_id}: unknown mistake {mistake!r}; choose from {sorted(mistakes)} or None.")
    try:
        std = float(noise)
    except (TypeError, ValueError):
        std = math.nan
    # NaN passes a `noise < 0` test, and NaN noise turns every action into a saturated one
    if not math.isfinite(std) or std < 0:
        raise ValueError(f"{env_id}: expert noise must be a finite number >= 0 (an action std); got {noise!r}.")
    if seed is None:
        seed = int(env.np_random.integers(2**31))
    return std, np.random.default_rng(seed)
