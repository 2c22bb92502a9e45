"""Compiled stage terms of Push a Ball (predicate, shaping, potential, task observation, the whole stage tracking of a
step), for one env or the rows of a batch (see :mod:`.kernels` for why compiled, and how one code serves both)."""

from __future__ import annotations

import math

from numba import njit

from stagegym.envs.abb.kernels import F2, I1, R1, R2, R3, W3, row_diverged, staged

# --------------------------------------------------------------------------- Push a Ball's stage terms
# The stage predicate and shaping of Push a Ball, for one env or the rows of a batch, so the batched vector
# env and the planners' twins track the stages of all their envs in one call, on the batch's own rows (no copy
# of each MjData back out). The single env calls the very same code on one-row views of its MjData.
#: slots of ``ids`` (the model ids the terms read) and of ``task`` (the per-env episode constants)
P_BALL, P_BALL_DOF, P_TARGET, P_TCP, P_FINGER_L, P_FINGER_R = range(6)
P_SX, P_SY, P_SZ, P_UX, P_UY, P_PX, P_PY = range(7)
#: the thresholds of the stages (the docs of stagegym.envs.abb.push_ball), in the order of ``consts``
P_CONSTS = ("TARGET_TOL", "START_TOL", "RETRACT_Z", "PUSH_Z")
_PUSH_ARGS = f"int64, int64, {R2}, {R2}, {R3}, {R3}, {R3}, {R2}, {I1}, {R1}"


@njit(cache=True)
def _ball_err(i, xpos, mocap_pos, ids) -> float:
    b, t = ids[P_BALL], ids[P_TARGET]
    return math.hypot(xpos[i, b, 0] - mocap_pos[i, t, 0], xpos[i, b, 1] - mocap_pos[i, t, 1])


@njit(cache=True)
def _ball_on_target(i, qvel, xpos, mocap_pos, ids, consts) -> bool:
    v = ids[P_BALL_DOF]
    speed = math.sqrt(qvel[i, v] * qvel[i, v] + qvel[i, v + 1] * qvel[i, v + 1] + qvel[i, v + 2] * qvel[i, v + 2])
    return _ball_err(i, xpos, mocap_pos, ids) <= consts[0] and speed < 0.02


@njit(cache=True)
def _start_terms(i, xpos, site_xpos, task, ids, consts) -> tuple[float, float]:
    """How far the ball moved from its start, and the tool's distance to the start pose."""
    b, c = ids[P_BALL], ids[P_TCP]
    moved = math.hypot(xpos[i, b, 0] - task[i, P_SX], xpos[i, b, 1] - task[i, P_SY])
    dx, dy, dz = site_xpos[i, c, 0] - task[i, P_PX], site_xpos[i, c, 1] - task[i, P_PY], site_xpos[i, c, 2] - consts[3]
    return moved, math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(f"boolean({_PUSH_ARGS})", cache=True)
def push_predicate(k, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts) -> bool:
    """Whether stage ``k`` of Push a Ball holds in env row ``i``."""
    c = ids[P_TCP]
    if k == 0:
        moved, to_start = _start_terms(i, xpos, site_xpos, task, ids, consts)
        opening = qpos[i, ids[P_FINGER_L]] + qpos[i, ids[P_FINGER_R]]
        return moved < 0.01 and opening < 0.01 and to_start <= consts[1]
    if not _ball_on_target(i, qvel, xpos, mocap_pos, ids, consts):
        return False
    if k == 1:  # the tool right behind the ball on the push line, at push height
        b = ids[P_BALL]
        rx, ry = xpos[i, b, 0] - site_xpos[i, c, 0], xpos[i, b, 1] - site_xpos[i, c, 1]
        ux, uy = task[i, P_UX], task[i, P_UY]
        along = rx * ux + ry * uy
        across = abs(rx * uy - ry * ux)
        return 0.0 <= along <= 0.09 and across <= 0.03 and site_xpos[i, c, 2] <= 0.05
    return site_xpos[i, c, 2] >= consts[2]


@njit(f"float64({_PUSH_ARGS})", cache=True)
def push_progress(k, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts) -> float:
    """The shaping term in [0, 1) of stage ``k`` in env row ``i``."""
    if k == 0:  # reaching the start pose counts only while the ball is still where it was
        moved, to_start = _start_terms(i, xpos, site_xpos, task, ids, consts)
        return (1.0 - math.tanh(8.0 * to_start)) * max(0.0, 1.0 - moved / 0.01)
    err = _ball_err(i, xpos, mocap_pos, ids)
    if k == 1:
        t = ids[P_TARGET]
        total = math.hypot(mocap_pos[i, t, 0] - task[i, P_SX], mocap_pos[i, t, 1] - task[i, P_SY])
        return max(0.0, 1.0 - err / max(total, 1e-9)) * 0.99
    # raising the arm counts only with the ball left on the target
    on_target = 1.0 if err <= consts[0] else 0.0
    tz = site_xpos[i, ids[P_TCP], 2]
    return on_target * min(max(tz - consts[3], 0.0) / (consts[2] - consts[3]), 1.0)


@njit(f"void({I1}, {F2}, {R2}, {R3}, {R3}, {R2}, {I1})", cache=True)
def push_task_obs(rows, out, qvel, xpos, mocap_pos, task, ids) -> None:
    """Push a Ball's 12 task terms of each env ``rows[r]`` into ``out[r]``: ball position and linear velocity,
    target position, the ball's start."""
    b, v, t = ids[P_BALL], ids[P_BALL_DOF], ids[P_TARGET]
    for r in range(rows.shape[0]):
        i = rows[r]
        o = out[r]
        for k in range(3):
            o[k] = xpos[i, b, k]
            o[3 + k] = qvel[i, v + k]
            o[6 + k] = mocap_pos[i, t, k]
            o[9 + k] = task[i, P_SX + k]


@njit(f"float64(int64, {_PUSH_ARGS})", cache=True)
def push_potential(k, num_stages, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts) -> float:
    """``StageEnv``'s potential of env row ``i`` at stage ``k``; 1 once every stage is done."""
    if k >= num_stages:
        return 1.0
    return staged(k, num_stages, push_progress(k, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts))


@njit(
    f"void({I1}, int64[:], int64[:], int64, {W3}, int64[:], "
    f"{R2}, {R2}, {R3}, {R3}, {R3}, {R2}, {I1}, {R1}, int64[:], boolean[:], float64[:])",
    cache=True,
)
def push_track(rows, stage, seen, num_stages, warning, kinds, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts, completed, unstable, potential):
    """One control step's stage tracking of the envs ``rows`` after their physics, as ``StageEnv._track_step``
    does it for one env: the divergence check (MuJoCo's warning counts of ``kinds``, ``warning[i, k, 1]`` as a
    ``mujoco.batch`` binds them, against ``seen``; finite positions, velocities and mocap poses), then the
    predicate of the current stage (``stage`` advances on success) and the potential. ``stage``, ``seen`` and the
    outputs have one entry per row; ``potential`` is left alone for a diverged env (as the single env leaves its own)."""
    for r in range(rows.shape[0]):
        i = rows[r]
        unstable[r] = row_diverged(i, r, seen, warning, kinds, qpos, qvel, mocap_pos)
        completed[r] = -1
        if unstable[r]:
            continue
        k = stage[r]
        if k < num_stages and push_predicate(k, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts):
            stage[r] = k + 1
            completed[r] = k
        potential[r] = push_potential(stage[r], num_stages, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts)


