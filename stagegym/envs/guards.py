"""What an env step checks on its way in and out: the action (shape, dtype, finiteness, the box) and the
observation (finite, or made safe after a diverged step). Shared by every ``StageEnv``; the common case of
each is one compiled call (``stagegym.sim.kernels``)."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from stagegym.sim.kernels import all_finite, clip_action

#: MuJoCo warnings that mean the simulation blew up (MuJoCo resets the data when they fire)
DIVERGENCE_WARNINGS = np.array(
    [int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQVEL), int(mujoco.mjtWarning.mjWARN_BADQACC)],
    dtype=np.int64,
)
#: action dtypes that the compiled check takes (others go through the general path)
_FAST_ACTION_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def action_bounds(space: spaces.Box) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The bounds the compiled action check clips to: float32 copies of a float32 box's, else None (such a box
    takes the general path)."""
    if space.dtype != np.float32:
        return None, None
    return np.ascontiguousarray(space.low, dtype=np.float32), np.ascontiguousarray(space.high, dtype=np.float32)


def check_action(env_id: str, space: spaces.Box, action: Any, low: np.ndarray | None, high: np.ndarray | None) -> np.ndarray:
    """``action`` as float64 clipped into ``space``; a clear ValueError for a wrong shape or dtype or a
    non-finite entry. ``low``, ``high``: :func:`action_bounds` of ``space``."""
    if type(action) is np.ndarray and action.shape == space.shape and action.dtype in _FAST_ACTION_DTYPES and low is not None:
        arr, finite = clip_action(action, low, high)
        if finite:  # the common case, one compiled call; errors take the path below
            return arr
    try:
        arr = np.asarray(action)
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"{env_id}: action must be an array of shape {space.shape}; got {action!r}.") from exc
    if arr.dtype.kind not in "fiu":
        raise ValueError(
            f"{env_id}: action must be a real-valued float array of shape {space.shape} "
            f"(e.g. np.float32) in [{space.low.min():g}, {space.high.max():g}]; got dtype {arr.dtype}."
        )
    if arr.shape != space.shape:
        raise ValueError(f"{env_id}: action must have shape {space.shape} (see env.action_space); got shape {arr.shape}.")
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(
            f"{env_id}: action contains NaN or inf at index {np.flatnonzero(bad).tolist()}; "
            "actions must be finite (out-of-range finite values are clipped)."
        )
    return np.clip(arr, space.low, space.high)


def obs_finite(obs: Any) -> bool:
    """Whether every float array of an observation is finite (uint8 pixels always are)."""
    if type(obs) is np.ndarray and obs.dtype == np.float32 and obs.ndim == 1:
        return all_finite(obs)  # a state observation: one compiled call
    parts = obs.values() if isinstance(obs, dict) else (obs,)
    return all(p.dtype.kind != "f" or bool(np.isfinite(p).all()) for p in parts)


def safe_obs(obs: Any, space: spaces.Space, max_depth: float) -> Any:
    """The observation of a diverged step made finite and put inside the observation space: NaN and inf
    become 0 in the state and the far plane (``max_depth``) in depth. The episode ends on this step, so the
    observation carries no information; it only has to be safe to store and to feed a network."""

    def fix(arr: np.ndarray, box: spaces.Box, fill: float) -> np.ndarray:
        if arr.dtype.kind != "f":
            return arr
        out = np.nan_to_num(arr, nan=fill, posinf=fill, neginf=fill)
        return np.clip(out, box.low, box.high).astype(box.dtype)

    if isinstance(obs, dict):
        fills = {"state": 0.0, "depth": max_depth}
        return {k: fix(v, space[k], fills.get(k, 0.0)) for k, v in obs.items()}
    return fix(obs, space, 0.0)
