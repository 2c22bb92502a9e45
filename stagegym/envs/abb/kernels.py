"""Compiled per-step kernels of the ABB arm: the controller (tool target, IK, clips, jaw) and the arm's
observation terms, for one env or the rows of a batch; and the stage terms of Push a Ball, Tetris and Kit Assembly
(predicate, shaping, potential, task observation, the whole stage tracking of a step), likewise.

Why compiled (numba): a control step's physics is 250-450 us and the Python around it was 60-100 us,
spread over dozens of 1-3 us numpy and MuJoCo calls on 3- to 7-vectors; one call of a loop compiled to
machine code does the same work in about a microsecond. Every kernel takes arrays with a leading batch
axis and a list of ``rows`` to work on: a single env passes its ``MjData`` fields as one-row views
(``d.qpos[None]``), the batched vector env the rows of its ``mujoco.batch`` — the very same machine code
for both, so a batched env equals a single env bit for bit.

Floating point: no fast-math, so every operation is IEEE in program order (the results do not depend
on vectorisation). The tool Jacobian is formed from the joint axes and anchors (``xaxis``, ``xanchor``),
as ``mj_jacSite`` forms it for a chain of hinges: the same matrix to ~1e-16.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: the slot of the target yaw in the per-env controller state row (``target``: x, y, z, yaw)
TYAW = 3


#: the kernels' signatures, declared so that each compiles once (at import, then from numba's on-disk cache)
#: for every array layout: one-row views of an ``MjData`` and strided rows of a batch take the same code
#: (the data a kernel only reads is declared read-only: a batch binds computed fields as read-only arrays)
_I1, _F2 = "int64[:]", "float64[:, :]"
_R2, _R3 = "Array(float64, 2, 'A', readonly=True)", "Array(float64, 3, 'A', readonly=True)"


@njit("void(float64[:, :], float64[:], float64[:])", cache=True)
def _chol_solve6(a: np.ndarray, b: np.ndarray, x: np.ndarray) -> None:
    """Solve ``a @ x = b`` for a symmetric positive definite 6x6 ``a`` (Cholesky, in place in ``a``)."""
    n = 6
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d
    for i in range(n):  # forward: L y = b
        s = b[i]
        for k in range(i):
            s -= a[i, k] * x[k]
        x[i] = s / a[i, i]
    for i in range(n - 1, -1, -1):  # back: L^T x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= a[k, i] * x[k]
        x[i] = s / a[i, i]


@njit(f"void(int64, int64, {_I1}, {_R3}, {_R3}, {_R3}, {_F2})", cache=True)
def tool_jacobian(i: int, tcp: int, jnt: np.ndarray, site_xpos, xanchor, xaxis, jac: np.ndarray) -> None:
    """The 6xn Jacobian of site ``tcp`` over the first n hinges of ``jnt`` in env row ``i`` into ``jac``: per joint,
    linear ``axis x (site - anchor)`` over angular ``axis`` (``mj_jacSite``'s columns for those dofs)."""
    px, py, pz = site_xpos[i, tcp, 0], site_xpos[i, tcp, 1], site_xpos[i, tcp, 2]
    for k in range(jac.shape[1]):  # jnt may be longer (a padded row): the Jacobian's width decides
        j = jnt[k]
        ax, ay, az = xaxis[i, j, 0], xaxis[i, j, 1], xaxis[i, j, 2]
        dx, dy, dz = px - xanchor[i, j, 0], py - xanchor[i, j, 1], pz - xanchor[i, j, 2]
        jac[0, k] = ay * dz - az * dy
        jac[1, k] = az * dx - ax * dz
        jac[2, k] = ax * dy - ay * dx
        jac[3, k] = ax
        jac[4, k] = ay
        jac[5, k] = az


@njit(f"void({_I1}, {_R2}, boolean, {_R2}, {_F2}, {_R3}, {_R3}, {_R3}, {_R3}, {_F2}, int64[:, :], {_R2})", cache=True)
def arm_apply(
    rows: np.ndarray,
    actions: np.ndarray,
    ee: bool,
    qpos: np.ndarray,
    ctrl: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    xanchor: np.ndarray,
    xaxis: np.ndarray,
    target: np.ndarray,
    ids: np.ndarray,
    consts: np.ndarray,
) -> None:
    """The controller of :class:`~stagegym.envs.abb.robot.ArmController` for each env ``rows[r]`` with action
    ``actions[r]``: move its tool target (``target[row]``) and write its 8 controls into ``ctrl[row]``.

    ``ids`` (3, 8): the 7 joints' qpos addresses, actuator ids and joint ids, then (tool site, gripper
    actuator, 0) in the last column. ``consts`` (7, 7): joint lower and upper limits, the largest joint step,
    the home posture, the workspace's low and high corners (3 each, zero padded), then (pos_step, max_lead,
    yaw_step, joint_step, jaw_step, damping, null_gain) and, in ``consts[5, 3]``, the jaw travel.
    """
    qadr, cadr, jnt = ids[0], ids[1], ids[2]
    tcp, grip = ids[0, 7], ids[1, 7]
    low, high, max_dq, home = consts[0], consts[1], consts[2], consts[3]
    ws_low, ws_high, gains = consts[4], consts[5], consts[6]
    pos_step, lead, yaw_step, joint_step = gains[0], gains[1], gains[2], gains[3]
    jaw_step, damping, null_gain, travel = gains[4], gains[5], gains[6], consts[5, 3]
    jac = np.empty((6, 7))
    jjt = np.empty((6, 6))
    chol = np.empty((6, 6))
    err = np.empty(6)
    x = np.empty(6)
    x0 = np.empty(6)
    jnull = np.empty(6)
    null = np.empty(7)
    dq = np.empty(7)
    q = np.empty(7)
    for r in range(rows.shape[0]):
        i = rows[r]
        a = actions[r]
        for k in range(7):
            q[k] = qpos[i, qadr[k]]
        if ee:
            t = target[i]
            for k in range(3):
                tool = site_xpos[i, tcp, k]
                step = min(max(t[k] + a[k] * pos_step - tool, -lead), lead)
                t[k] = min(max(tool + step, ws_low[k]), ws_high[k])
            t[TYAW] = min(max(t[TYAW] + a[3] * yaw_step, -math.pi), math.pi)
            tool_jacobian(i, tcp, jnt, site_xpos, xanchor, xaxis, jac)
            px, py, pz = site_xpos[i, tcp, 0], site_xpos[i, tcp, 1], site_xpos[i, tcp, 2]
            # position error, then the axis-angle rotation error towards the tool pointing down turned by
            # the target yaw (goal = Rz(yaw) @ diag(1, -1, -1)), read off the skew part of goal @ rot.T
            m = site_xmat[i, tcp]
            c, s = math.cos(t[TYAW]), math.sin(t[TYAW])
            m21, m12 = -m[5], s * m[6] - c * m[7]
            m02, m20 = c * m[6] + s * m[7], -m[2]
            m10, m01 = s * m[0] - c * m[1], c * m[3] + s * m[4]
            err[0], err[1], err[2] = t[0] - px, t[1] - py, t[2] - pz
            err[3], err[4], err[5] = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
            # damped least squares for the tool; the null-space pull towards home is projected with the
            # (almost) exact pseudo-inverse, so that it never disturbs the tool
            for u in range(6):
                for v in range(6):
                    acc = 0.0
                    for k in range(7):
                        acc += jac[u, k] * jac[v, k]
                    jjt[u, v] = acc
            for u in range(6):
                for v in range(6):
                    chol[u, v] = jjt[u, v]
                chol[u, u] += damping * damping
            _chol_solve6(chol, err, x)
            for k in range(7):
                null[k] = null_gain * (home[k] - q[k])
            for u in range(6):
                acc = 0.0
                for k in range(7):
                    acc += jac[u, k] * null[k]
                jnull[u] = acc
            for u in range(6):
                for v in range(6):
                    chol[u, v] = jjt[u, v]
                chol[u, u] += 1e-8
            _chol_solve6(chol, jnull, x0)
            for u in range(6):
                x[u] -= x0[u]
            for k in range(7):
                acc = 0.0
                for u in range(6):
                    acc += jac[u, k] * x[u]
                dq[k] = acc + null[k]
        else:
            for k in range(7):
                dq[k] = a[k] * joint_step
        for k in range(7):
            v = min(max(dq[k], -max_dq[k]), max_dq[k]) + q[k]
            ctrl[i, cadr[k]] = min(max(v, low[k]), high[k])
        # the servo gripper moves its jaws at a bounded speed: snapping them open would fling an object
        jaw = travel * 0.5 * (1.0 - a[a.shape[0] - 1])
        prev = ctrl[i, grip]
        ctrl[i, grip] = min(max(jaw, prev - jaw_step), prev + jaw_step)


@njit(f"void({_I1}, {_F2}, boolean, {_R2}, {_R2}, {_R2}, {_R3}, {_R3}, {_R2}, {_I1}, {_I1}, {_I1}, int64, int64)", cache=True)
def arm_obs(
    rows: np.ndarray,
    out: np.ndarray,
    ee: bool,
    qpos: np.ndarray,
    qvel: np.ndarray,
    ctrl: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    target: np.ndarray,
    qadr: np.ndarray,
    dadr: np.ndarray,
    fingers: np.ndarray,
    tcp: int,
    grip: int,
) -> None:
    """The 25 arm terms of the state observation of each env ``rows[r]`` into ``out[r, :25]``: joint positions
    and velocities, jaw opening, tool position, tool yaw as sin/cos, the tool target relative to the tool
    (position and wrapped yaw; zero with joint control), and the jaw target relative to the jaw opening (the
    servo gripper's commanded opening, which moves at a bounded speed, minus the opening: in both control modes;
    it is what a closed hand presses with, and without it a hand closed on an object and one about to open look
    the same)."""
    for r in range(rows.shape[0]):
        i = rows[r]
        o = out[r]
        for k in range(7):
            o[k] = qpos[i, qadr[k]]
            o[7 + k] = qvel[i, dadr[k]]
        o[14] = qpos[i, fingers[0]] + qpos[i, fingers[1]]
        tx, ty, tz = site_xpos[i, tcp, 0], site_xpos[i, tcp, 1], site_xpos[i, tcp, 2]
        m = site_xmat[i, tcp]
        yaw = math.atan2(m[3], m[0])
        o[15], o[16], o[17] = tx, ty, tz
        o[18], o[19] = math.sin(yaw), math.cos(yaw)
        if ee:
            t = target[i]
            o[20], o[21], o[22] = t[0] - tx, t[1] - ty, t[2] - tz
            period = 2.0 * math.pi
            o[23] = (t[TYAW] - yaw + period / 2) % period - period / 2
        else:
            for k in range(20, 24):
                o[k] = 0.0
        o[24] = 2.0 * ctrl[i, grip] - o[14]


# --------------------------------------------------------------------------- Push a Ball's stage terms
# The stage predicate and shaping of Push a Ball, for one env or the rows of a batch, so the batched vector
# env and the planners' twins track the stages of all their envs in one call, on the batch's own rows (no copy
# of each MjData back out). The single env calls the very same code on one-row views of its MjData.
#: slots of ``ids`` (the model ids the terms read) and of ``task`` (the per-env episode constants)
P_BALL, P_BALL_DOF, P_TARGET, P_TCP, P_FINGER_L, P_FINGER_R = range(6)
P_SX, P_SY, P_SZ, P_UX, P_UY, P_PX, P_PY = range(7)
#: the thresholds of the stages (the docs of stagegym.envs.abb.push_ball), in the order of ``consts``
P_CONSTS = ("TARGET_TOL", "START_TOL", "RETRACT_Z", "PUSH_Z")
_PUSH_ARGS = f"int64, int64, {_R2}, {_R2}, {_R3}, {_R3}, {_R3}, {_R2}, {_I1}, Array(float64, 1, 'A', readonly=True)"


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


@njit(f"void({_I1}, {_F2}, {_R2}, {_R3}, {_R3}, {_R2}, {_I1})", cache=True)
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


@njit(cache=True)
def _staged(k, num_stages, progress) -> float:
    """``StageEnv``'s potential at stage ``k`` < ``num_stages``: ``(k + progress) / num_stages``, the progress
    clipped into [0, 0.999]."""
    return (k + min(max(progress, 0.0), 0.999)) / num_stages


@njit(f"float64(int64, {_PUSH_ARGS})", cache=True)
def push_potential(k, num_stages, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts) -> float:
    """``StageEnv``'s potential of env row ``i`` at stage ``k``; 1 once every stage is done."""
    if k >= num_stages:
        return 1.0
    return _staged(k, num_stages, push_progress(k, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts))


@njit(cache=True)
def _row_diverged(i, r, seen, warning, kinds, qpos, qvel, mocap_pos) -> bool:
    """The divergence check of env row ``i`` after its physics, as ``StageEnv._physics_diverged`` does it for one
    env: MuJoCo's warning counts of ``kinds`` (``warning[i, k, 1]``, as a ``mujoco.batch`` binds them) against
    ``seen[r]`` (updated), and finite positions, velocities and mocap poses."""
    count = 0
    for k in kinds:
        count += warning[i, k, 1]
    finite = True
    for v in qpos[i]:
        finite &= math.isfinite(v)
    for v in qvel[i]:
        finite &= math.isfinite(v)
    for row in mocap_pos[i]:
        for v in row:
            finite &= math.isfinite(v)
    diverged = count > seen[r] or not finite
    seen[r] = count
    return diverged


@njit(
    f"void({_I1}, int64[:], int64[:], int64, Array(int32, 3, 'A', readonly=True), int64[:], "
    f"{_R2}, {_R2}, {_R3}, {_R3}, {_R3}, {_R2}, {_I1}, Array(float64, 1, 'A', readonly=True), int64[:], boolean[:], float64[:])",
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
        unstable[r] = _row_diverged(i, r, seen, warning, kinds, qpos, qvel, mocap_pos)
        completed[r] = -1
        if unstable[r]:
            continue
        k = stage[r]
        if k < num_stages and push_predicate(k, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts):
            stage[r] = k + 1
            completed[r] = k
        potential[r] = push_potential(stage[r], num_stages, i, qpos, qvel, xpos, mocap_pos, site_xpos, task, ids, consts)


# --------------------------------------------------------------------------- Tetris's stage terms
# The stage predicate, shaping, set-down latch and task observation of Tetris, for one env or the rows of a
# batch (as Push a Ball's above). The grasp and touch checks read three contact sensors of the model (each
# pad against the block, with the contact normals; the desk against the block) instead of MuJoCo's contact
# list, which a ``mujoco.batch`` does not bind: the sensors hold the same contacts (``base.add_contact_sensor``; tests
# compare the two at every step of experts, mistakes and random actions).
#: slots of ``ids``: block body, its first dof, target mocap, tool site, the sensors' addresses in
#: ``sensordata`` (left pad, right pad, desk) and the contacts each pad sensor holds
T_BLOCK, T_BLOCK_DOF, T_TARGET, T_TCP, T_LEFT, T_RIGHT, T_DESK, T_SLOTS = range(8)
#: the thresholds of the stages (the docs of stagegym.envs.abb.tetris) and the block's half height, in the order of
#: ``consts``, then the grasp point in the block frame (x, y, z)
T_CONSTS = ("LIFT", "MOVE_TOL", "POS_TOL", "YAW_TOL", "HALF")
#: the per-env episode state in ``task``: whether the block was set down while held (the latch)
T_PLACED = 0
#: a pad's contact counts as pressing when its normal is within ~45 degrees of the closing axis
PINCH_COS = 0.7
_SENSOR_ARGS = (
    f"int64, int64, {_R2}, {_R3}, {_R3}, {_R3}, {_R3}, {_R3}, {_R3}, {_R3}, {_R2}, {_R2}, {_I1}, "
    "Array(float64, 1, 'A', readonly=True)"
)


@njit(cache=True)
def _pad_presses(i, adr, slots, sensordata, ax, ay, az) -> bool:
    """Whether a pad sensor (``found`` then the normal, per contact slot) holds a contact whose normal lies along
    the closing axis: ``|normal . axis| > PINCH_COS`` (a pad pressing on the object with its inner face)."""
    n = min(int(sensordata[i, adr]), slots)
    for j in range(n):
        o = adr + 4 * j
        if abs(sensordata[i, o + 1] * ax + sensordata[i, o + 2] * ay + sensordata[i, o + 3] * az) > PINCH_COS:
            return True
    return False


@njit(cache=True)
def pads_hold(i, site_xmat, sensordata, tcp, left, right, slots) -> bool:
    """A two-sided pinch: each pad's contact sensor (at ``left``, ``right`` in ``sensordata``) holds a contact
    pressing along the closing axis (column 0 of the tool's row-major rotation)."""
    m = site_xmat[i, tcp]
    ax, ay, az = m[0], m[3], m[6]
    return _pad_presses(i, left, slots, sensordata, ax, ay, az) and _pad_presses(i, right, slots, sensordata, ax, ay, az)


@njit(cache=True)
def tetris_held(i, site_xmat, sensordata, ids) -> bool:
    """Both pads pinch the block."""
    return pads_hold(i, site_xmat, sensordata, ids[T_TCP], ids[T_LEFT], ids[T_RIGHT], ids[T_SLOTS])


@njit(cache=True)
def _wrapped(a) -> float:
    period = 2.0 * math.pi
    return (a + period / 2) % period - period / 2


@njit(cache=True)
def _quat_yaw(q) -> float:
    w, x, y, z = q[0], q[1], q[2], q[3]
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@njit(cache=True)
def _tetris_terms(i, xpos, xquat, mocap_pos, mocap_quat, ids, consts) -> tuple[float, float, float]:
    """The block's lift above the desk, its distance to the outline in the desk plane and its yaw error."""
    b, t = ids[T_BLOCK], ids[T_TARGET]
    lift = xpos[i, b, 2] - consts[4]
    err = math.hypot(xpos[i, b, 0] - mocap_pos[i, t, 0], xpos[i, b, 1] - mocap_pos[i, t, 1])
    yaw_err = abs(_wrapped(_quat_yaw(xquat[i, b]) - _quat_yaw(mocap_quat[i, t])))
    return lift, err, yaw_err


@njit(f"boolean({_SENSOR_ARGS})", cache=True)
def tetris_predicate(k, i, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts) -> bool:
    """Whether stage ``k`` of Tetris holds in env row ``i``."""
    lift, err, yaw_err = _tetris_terms(i, xpos, xquat, mocap_pos, mocap_quat, ids, consts)
    if k < 3:
        if not tetris_held(i, site_xmat, sensordata, ids):
            return False
        if k == 0:
            return True
        if k == 1:
            return lift >= consts[0]
        return lift >= 0.02 and err <= consts[1] and yaw_err <= consts[3]
    # put down: released (no pad touches the block), upright, on the desk, at rest, on the outline, set down while held
    v = ids[T_BLOCK_DOF]
    speed = math.sqrt(qvel[i, v] * qvel[i, v] + qvel[i, v + 1] * qvel[i, v + 1] + qvel[i, v + 2] * qvel[i, v + 2])
    touched = sensordata[i, ids[T_LEFT]] > 0 or sensordata[i, ids[T_RIGHT]] > 0
    return (
        task[i, T_PLACED] > 0.5
        and not touched
        and xmat[i, ids[T_BLOCK], 8] > 0.995
        and abs(lift) < 0.004
        and speed < 0.02
        and err <= consts[2]
        and yaw_err <= consts[3]
    )


@njit(f"float64({_SENSOR_ARGS})", cache=True)
def tetris_progress(k, i, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts) -> float:
    """The shaping term in [0, 1) of stage ``k`` in env row ``i``: tool to grasp point, lift, block to outline,
    placement error."""
    lift, err, _ = _tetris_terms(i, xpos, xquat, mocap_pos, mocap_quat, ids, consts)
    if k == 0:
        b, c = ids[T_BLOCK], ids[T_TCP]
        u, v, w = consts[5], consts[6], consts[7]
        d2 = 0.0
        for a in range(3):
            p = xpos[i, b, a] + xmat[i, b, 3 * a] * u + xmat[i, b, 3 * a + 1] * v + xmat[i, b, 3 * a + 2] * w
            d2 += (site_xpos[i, c, a] - p) ** 2
        return 1.0 - math.tanh(10.0 * math.sqrt(d2))
    if k == 3:
        return 1.0 - math.tanh(10.0 * (err + abs(lift)))
    held = 1.0 if tetris_held(i, site_xmat, sensordata, ids) else 0.0
    if k == 1:
        return held * min(lift / consts[0], 1.0)
    return held * (1.0 - math.tanh(8.0 * err))


@njit(f"void(int64, int64, {_R3}, {_R3}, {_R2}, {_F2}, {_I1}, Array(float64, 1, 'A', readonly=True))", cache=True)
def tetris_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts) -> None:
    """The set-down latch of env row ``i`` while it works on ``put_down`` (``k`` = 3): held by both pads, the block
    touching the desk sets it, carried more than 1 cm above the desk clears it; once released it keeps its value. So a
    block let go in the air and dropped onto its outline (the outcome reached the wrong way) does not count as
    placed, while the jaws loosening or the block bouncing as it is released does not undo a proper placement."""
    if k < 3 or not tetris_held(i, site_xmat, sensordata, ids):
        return
    if sensordata[i, ids[T_DESK]] > 0:
        task[i, T_PLACED] = 1.0
    elif xpos[i, ids[T_BLOCK], 2] - consts[4] > 0.01:
        task[i, T_PLACED] = 0.0


@njit(f"void({_I1}, {_F2}, {_R2}, {_R3}, {_R3}, {_R3}, {_R3}, {_I1})", cache=True)
def tetris_task_obs(rows, out, qvel, xpos, xquat, mocap_pos, mocap_quat, ids) -> None:
    """Tetris's 15 task terms of each env ``rows[r]`` into ``out[r]``: block position, orientation (quaternion)
    and linear velocity, target position, the target's yaw as sin and cos."""
    b, v, t = ids[T_BLOCK], ids[T_BLOCK_DOF], ids[T_TARGET]
    for r in range(rows.shape[0]):
        i = rows[r]
        o = out[r]
        for k in range(3):
            o[k] = xpos[i, b, k]
            o[7 + k] = qvel[i, v + k]
            o[10 + k] = mocap_pos[i, t, k]
        for k in range(4):
            o[3 + k] = xquat[i, b, k]
        yaw = _quat_yaw(mocap_quat[i, t])
        o[13], o[14] = math.sin(yaw), math.cos(yaw)


# --------------------------------------------------------------------------- Kit Assembly's stage terms
# As Tetris's: the grasp and touch checks read five contact sensors (each pad against the tray and against the
# nut, with the normals; the tray's floor against the nut), see ``KitAssemblyEnv``.
#: slots of ``ids``: tray body, nut body, the nut's first dof, target mocap, tool site, the sensors' addresses
#: (left / right pad on the tray, left / right pad on the nut, tray floor on the nut), contacts per pad sensor
(K_TRAY, K_NUT, K_NUT_DOF, K_TARGET, K_TCP, K_LEFT_TRAY, K_RIGHT_TRAY, K_LEFT_NUT, K_RIGHT_NUT, K_FLOOR_NUT, K_SLOTS) = range(11)
#: the thresholds and sizes of the stages (the docs of stagegym.envs.abb.kit_assembly), in the order of ``consts``,
#: then the tab's centre and the slot in the tray frame (x, y, z each)
K_CONSTS = ("POS_TOL", "YAW_TOL", "SLOT_TOL", "FLOOR_H", "NUT_HALF_H")
#: the per-env episode state in ``task``: whether the nut was set down while held (the latch)
K_PLACED = 0


@njit(cache=True)
def _on_tray(i, xpos, xmat, ids, u, v, w) -> tuple[float, float, float]:
    """World position of the point ``(u, v, w)`` of the tray frame."""
    b = ids[K_TRAY]
    x = xpos[i, b, 0] + xmat[i, b, 0] * u + xmat[i, b, 1] * v + xmat[i, b, 2] * w
    y = xpos[i, b, 1] + xmat[i, b, 3] * u + xmat[i, b, 4] * v + xmat[i, b, 5] * w
    z = xpos[i, b, 2] + xmat[i, b, 6] * u + xmat[i, b, 7] * v + xmat[i, b, 8] * w
    return x, y, z


@njit(cache=True)
def kit_holds(i, site_xmat, sensordata, ids, nut) -> bool:
    """Both pads pinch the nut (``nut``) or the tray."""
    left, right = (ids[K_LEFT_NUT], ids[K_RIGHT_NUT]) if nut else (ids[K_LEFT_TRAY], ids[K_RIGHT_TRAY])
    return pads_hold(i, site_xmat, sensordata, ids[K_TCP], left, right, ids[K_SLOTS])


@njit(cache=True)
def _tray_terms(i, xpos, xquat, mocap_pos, mocap_quat, ids, consts) -> tuple[float, bool]:
    """The tray's distance to its outline in the desk plane, and whether it lies in place (within the position and
    yaw tolerances, on the desk)."""
    b, t = ids[K_TRAY], ids[K_TARGET]
    xy = math.hypot(xpos[i, b, 0] - mocap_pos[i, t, 0], xpos[i, b, 1] - mocap_pos[i, t, 1])
    yaw = abs(_wrapped(_quat_yaw(xquat[i, b]) - _quat_yaw(mocap_quat[i, t])))
    return xy, xy <= consts[0] and yaw <= consts[1] and xpos[i, b, 2] < 0.004


@njit(cache=True)
def _slot_err(i, xpos, xmat, ids, consts) -> float:
    sx, sy, _ = _on_tray(i, xpos, xmat, ids, consts[8], consts[9], consts[10])
    n = ids[K_NUT]
    return math.hypot(xpos[i, n, 0] - sx, xpos[i, n, 1] - sy)


@njit(f"boolean({_SENSOR_ARGS})", cache=True)
def kit_predicate(k, i, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts) -> bool:
    """Whether stage ``k`` of Kit Assembly holds in env row ``i``."""
    if k == 0:
        return kit_holds(i, site_xmat, sensordata, ids, False)
    if k == 3:
        return kit_holds(i, site_xmat, sensordata, ids, True) and xpos[i, ids[K_NUT], 2] - consts[4] >= 0.03
    _, in_place = _tray_terms(i, xpos, xquat, mocap_pos, mocap_quat, ids, consts)
    if k == 1:
        return kit_holds(i, site_xmat, sensordata, ids, False) and in_place
    n, c = ids[K_NUT], ids[K_TCP]
    if k == 2:  # the tray let go in place, the tool over the nut
        touched = sensordata[i, ids[K_LEFT_TRAY]] > 0 or sensordata[i, ids[K_RIGHT_TRAY]] > 0
        dz = site_xpos[i, c, 2] - (xpos[i, n, 2] + consts[4])
        above = math.hypot(site_xpos[i, c, 0] - xpos[i, n, 0], site_xpos[i, c, 1] - xpos[i, n, 1]) <= 0.015 and 0.01 <= dz <= 0.08
        return not touched and in_place and above
    # place the nut: released, on the tray floor, upright, at rest, on the slot, set down while held; tray in place
    v = ids[K_NUT_DOF]
    speed = math.sqrt(qvel[i, v] * qvel[i, v] + qvel[i, v + 1] * qvel[i, v + 1] + qvel[i, v + 2] * qvel[i, v + 2])
    touched = sensordata[i, ids[K_LEFT_NUT]] > 0 or sensordata[i, ids[K_RIGHT_NUT]] > 0
    return (
        task[i, K_PLACED] > 0.5
        and not touched
        and sensordata[i, ids[K_FLOOR_NUT]] > 0
        and abs(xmat[i, n, 8]) > 0.98
        and speed < 0.02
        and _slot_err(i, xpos, xmat, ids, consts) <= consts[2]
        and in_place
    )


@njit(f"float64({_SENSOR_ARGS})", cache=True)
def kit_progress(k, i, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts) -> float:
    """The shaping term in [0, 1) of stage ``k`` in env row ``i``: tool to the tab, tray to its outline, tool to
    4 cm above the nut, nut lift, nut to the slot."""
    n, c = ids[K_NUT], ids[K_TCP]
    if k == 0:
        hx, hy, hz = _on_tray(i, xpos, xmat, ids, consts[5], consts[6], consts[7])
        dx, dy, dz = site_xpos[i, c, 0] - hx, site_xpos[i, c, 1] - hy, site_xpos[i, c, 2] - hz
        return 1.0 - math.tanh(10.0 * math.sqrt(dx * dx + dy * dy + dz * dz))
    if k == 1:
        held = 1.0 if kit_holds(i, site_xmat, sensordata, ids, False) else 0.0
        xy, _ = _tray_terms(i, xpos, xquat, mocap_pos, mocap_quat, ids, consts)
        return held * (1.0 - math.tanh(8.0 * xy))
    if k == 2:
        dx, dy, dz = site_xpos[i, c, 0] - xpos[i, n, 0], site_xpos[i, c, 1] - xpos[i, n, 1], site_xpos[i, c, 2] - (xpos[i, n, 2] + 0.04)
        return 1.0 - math.tanh(8.0 * math.sqrt(dx * dx + dy * dy + dz * dz))
    lift = xpos[i, n, 2] - consts[4]
    if k == 3:
        held = 1.0 if kit_holds(i, site_xmat, sensordata, ids, True) else 0.0
        return held * min(lift / 0.03, 1.0)
    return 1.0 - math.tanh(10.0 * (_slot_err(i, xpos, xmat, ids, consts) + max(lift - consts[3], 0.0)))


@njit(f"void(int64, int64, {_R3}, {_R3}, {_R2}, {_F2}, {_I1}, Array(float64, 1, 'A', readonly=True))", cache=True)
def kit_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts) -> None:
    """The set-down latch of env row ``i`` while it works on ``place_nut`` (``k`` = 4): held by both pads, the nut
    touching the tray floor sets it, carried more than 1 cm above the floor clears it (see :func:`tetris_after_physics`)."""
    if k < 4 or not kit_holds(i, site_xmat, sensordata, ids, True):
        return
    if sensordata[i, ids[K_FLOOR_NUT]] > 0:
        task[i, K_PLACED] = 1.0
    elif xpos[i, ids[K_NUT], 2] - xpos[i, ids[K_TRAY], 2] - consts[3] - consts[4] > 0.01:
        task[i, K_PLACED] = 0.0


@njit(f"void({_I1}, {_F2}, {_R3}, {_R3}, {_R3}, {_R3}, {_I1})", cache=True)
def kit_task_obs(rows, out, xpos, xquat, mocap_pos, mocap_quat, ids) -> None:
    """Kit Assembly's 19 task terms of each env ``rows[r]`` into ``out[r]``: tray position and quaternion, nut
    position and quaternion, target position, the target's yaw as sin and cos."""
    b, n, t = ids[K_TRAY], ids[K_NUT], ids[K_TARGET]
    for r in range(rows.shape[0]):
        i = rows[r]
        o = out[r]
        for k in range(3):
            o[k] = xpos[i, b, k]
            o[7 + k] = xpos[i, n, k]
            o[14 + k] = mocap_pos[i, t, k]
        for k in range(4):
            o[3 + k] = xquat[i, b, k]
            o[10 + k] = xquat[i, n, k]
        yaw = _quat_yaw(mocap_quat[i, t])
        o[17], o[18] = math.sin(yaw), math.cos(yaw)


# --------------------------------------------------------------------------- the tasks that read contact sensors
# One entry for Tetris and Kit Assembly (``kind``), so the envs (``SensorStageEnv``) and the batched hooks
# (``SensorTrackedHooks``) share one path; numba compiles both branches into each.
#: the tasks, as ``kind``
TETRIS, KIT = 0, 1


@njit(f"boolean(int64, {_SENSOR_ARGS})", cache=True)
def sensor_predicate(kind, k, i, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts) -> bool:
    """Whether stage ``k`` of the task ``kind`` holds in env row ``i``."""
    args = (qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts)
    return tetris_predicate(k, i, *args) if kind == TETRIS else kit_predicate(k, i, *args)


@njit(f"float64(int64, {_SENSOR_ARGS})", cache=True)
def sensor_progress(kind, k, i, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts) -> float:
    """The shaping term of stage ``k`` of the task ``kind`` in env row ``i``."""
    args = (qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts)
    return tetris_progress(k, i, *args) if kind == TETRIS else kit_progress(k, i, *args)


@njit(f"float64(int64, int64, {_SENSOR_ARGS})", cache=True)
def sensor_potential(kind, k, num_stages, i, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts) -> float:
    """``StageEnv``'s potential of env row ``i`` of the task ``kind`` at stage ``k``; 1 once every stage is done."""
    if k >= num_stages:
        return 1.0
    args = (qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts)
    return _staged(k, num_stages, sensor_progress(kind, k, i, *args))


@njit(f"void(int64, int64, int64, {_R3}, {_R3}, {_R2}, {_F2}, {_I1}, Array(float64, 1, 'A', readonly=True))", cache=True)
def sensor_after_physics(kind, k, i, xpos, site_xmat, sensordata, task, ids, consts) -> None:
    """The set-down latch of env row ``i`` of the task ``kind`` (:func:`tetris_after_physics`, :func:`kit_after_physics`)."""
    if kind == TETRIS:
        tetris_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts)
    else:
        kit_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts)


@njit(f"void(int64, {_I1}, {_F2}, {_R2}, {_R3}, {_R3}, {_R3}, {_R3}, {_I1})", cache=True)
def sensor_task_obs(kind, rows, out, qvel, xpos, xquat, mocap_pos, mocap_quat, ids) -> None:
    """The task observation terms of the task ``kind`` (:func:`tetris_task_obs`, :func:`kit_task_obs`)."""
    if kind == TETRIS:
        tetris_task_obs(rows, out, qvel, xpos, xquat, mocap_pos, mocap_quat, ids)
    else:
        kit_task_obs(rows, out, xpos, xquat, mocap_pos, mocap_quat, ids)


@njit(
    f"void(int64, {_I1}, int64[:], int64[:], int64, Array(int32, 3, 'A', readonly=True), int64[:], {_R2}, {_R2}, {_R3}, {_R3}, "
    f"{_R3}, {_R3}, {_R3}, {_R3}, {_R3}, {_R2}, {_F2}, {_I1}, Array(float64, 1, 'A', readonly=True), int64[:], boolean[:], float64[:])",
    cache=True,
)
def sensor_track(
    kind, rows, stage, seen, num_stages, warning, kinds, qpos, qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat,
    sensordata, task, ids, consts, completed, unstable, potential,
):  # fmt: skip
    """One control step's stage tracking of the envs ``rows`` of the task ``kind`` (see :func:`push_track`), with
    the set-down latch between the divergence check and the predicate, as ``StageEnv._track_step`` runs
    ``_after_physics``."""
    for r in range(rows.shape[0]):
        i = rows[r]
        unstable[r] = _row_diverged(i, r, seen, warning, kinds, qpos, qvel, mocap_pos)
        completed[r] = -1
        if unstable[r]:
            continue
        k = stage[r]
        sensor_after_physics(kind, k, i, xpos, site_xmat, sensordata, task, ids, consts)
        args = (qvel, xpos, xquat, xmat, mocap_pos, mocap_quat, site_xpos, site_xmat, sensordata, task, ids, consts)
        if k < num_stages and sensor_predicate(kind, k, i, *args):
            stage[r] = k + 1
            completed[r] = k
        potential[r] = sensor_potential(kind, stage[r], num_stages, i, *args)
