"""Exact save and restore of MuJoCo physics state."""

from __future__ import annotations

import mujoco
import numpy as np

#: Everything mj_step reads: time, qpos, qvel, act, warm-start, ctrl, mocap poses, plugin state,
#: equality activation. Restoring it reproduces the next steps bit for bit.
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def physics_state_size(model: mujoco.MjModel) -> int:
    return int(mujoco.mj_stateSize(model, STATE_SPEC))


def get_physics_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    out = np.empty(physics_state_size(model), dtype=np.float64)
    mujoco.mj_getState(model, data, out, STATE_SPEC)
    return out


def set_physics_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Restore a state from :func:`get_physics_state` and recompute derived quantities."""
    mujoco.mj_setState(model, data, np.ascontiguousarray(state, dtype=np.float64), STATE_SPEC)
    mujoco.mj_forward(model, data)
