"""Compiled per-step kernels of the ABB arm: the controller (tool target, IK, clips, jaw) and the arm's
observation terms, for one env or the rows of a batch, and what the tasks' stage kernels share (their
signatures, the divergence check of a row, the potential of a stage); the tasks' own stage terms are in
:mod:`.push_kernels` (Push a Ball) and :mod:`.sensor_kernels` (Tetris, Kit Assembly).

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
I1, F2 = "int64[:]", "float64[:, :]"  # shared with push_kernels and sensor_kernels
R2, R3 = "Array(float64, 2, 'A', readonly=True)", "Array(float64, 3, 'A', readonly=True)"
R1, W3 = "Array(float64, 1, 'A', readonly=True)", "Array(int32, 3, 'A', readonly=True)"  # constants; warning counters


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


@njit(f"void(int64, int64, {I1}, {R3}, {R3}, {R3}, {F2})", cache=True)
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


@njit(f"void({I1}, {R2}, boolean, {R2}, {F2}, {R3}, {R3}, {R3}, {R3}, {F2}, int64[:, :], {R2})", cache=True)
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


@njit(cache=True)
def wrapped(a) -> float:
    """An angle wrapped into [-pi, pi)."""
    period = 2.0 * math.pi
    return (a + period / 2) % period - period / 2


@njit(f"void({I1}, {F2}, boolean, {R2}, {R2}, {R2}, {R3}, {R3}, {R2}, {I1}, {I1}, {I1}, int64, int64)", cache=True)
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
            o[23] = wrapped(t[TYAW] - yaw)
        else:
            for k in range(20, 24):
                o[k] = 0.0
        o[24] = 2.0 * ctrl[i, grip] - o[14]


# --------------------------------------------------------------------------- shared by the stage kernels
@njit(cache=True)
def staged(k, num_stages, progress) -> float:
    """``StageEnv``'s potential at stage ``k`` < ``num_stages``: ``(k + progress) / num_stages``, the progress
    clipped into [0, 0.999]."""
    return (k + min(max(progress, 0.0), 0.999)) / num_stages


@njit(cache=True)
def row_diverged(i, r, seen, warning, kinds, qpos, qvel, mocap_pos) -> bool:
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
