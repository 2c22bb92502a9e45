"""Compiled stage terms of the ABB tasks whose grasp and touch checks read contact sensors, Tetris and Kit
Assembly (predicate, shaping, set-down latch, potential, task observation, the whole stage tracking of a step),
for one env or the rows of a batch (see :mod:`.kernels` for why compiled, and how one code serves both)."""

from __future__ import annotations

import math

from numba import njit

from stagegym.envs.abb.kernels import F2, I1, R1, R2, R3, W3, row_diverged, staged, wrapped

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
#: the per-env episode state in ``task`` of both tasks: whether the object was set down while held (the latch)
PLACED = 0
#: a pad's contact counts as pressing when its normal is within ~45 degrees of the closing axis
PINCH_COS = 0.7
_SENSOR_ARGS = (
    f"int64, int64, {R2}, {R3}, {R3}, {R3}, {R3}, {R3}, {R3}, {R3}, {R2}, {R2}, {I1}, "
    f"{R1}"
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
def _quat_yaw(q) -> float:
    w, x, y, z = q[0], q[1], q[2], q[3]
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@njit(cache=True)
def _tetris_terms(i, xpos, xquat, mocap_pos, mocap_quat, ids, consts) -> tuple[float, float, float]:
    """The block's lift above the desk, its distance to the outline in the desk plane and its yaw error."""
    b, t = ids[T_BLOCK], ids[T_TARGET]
    lift = xpos[i, b, 2] - consts[4]
    err = math.hypot(xpos[i, b, 0] - mocap_pos[i, t, 0], xpos[i, b, 1] - mocap_pos[i, t, 1])
    yaw_err = abs(wrapped(_quat_yaw(xquat[i, b]) - _quat_yaw(mocap_quat[i, t])))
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
        task[i, PLACED] > 0.5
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


@njit(f"void(int64, int64, {R3}, {R3}, {R2}, {F2}, {I1}, {R1})", cache=True)
def tetris_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts) -> None:
    """The set-down latch of env row ``i`` while it works on ``put_down`` (``k`` = 3): held by both pads, the block
    touching the desk sets it, carried more than 1 cm above the desk clears it; once released it keeps its value. So a
    block let go in the air and dropped onto its outline (the outcome reached the wrong way) does not count as
    placed, while the jaws loosening or the block bouncing as it is released does not undo a proper placement."""
    if k < 3 or not tetris_held(i, site_xmat, sensordata, ids):
        return
    if sensordata[i, ids[T_DESK]] > 0:
        task[i, PLACED] = 1.0
    elif xpos[i, ids[T_BLOCK], 2] - consts[4] > 0.01:
        task[i, PLACED] = 0.0


@njit(f"void({I1}, {F2}, {R2}, {R3}, {R3}, {R3}, {R3}, {I1})", cache=True)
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
    yaw = abs(wrapped(_quat_yaw(xquat[i, b]) - _quat_yaw(mocap_quat[i, t])))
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
        task[i, PLACED] > 0.5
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


@njit(f"void(int64, int64, {R3}, {R3}, {R2}, {F2}, {I1}, {R1})", cache=True)
def kit_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts) -> None:
    """The set-down latch of env row ``i`` while it works on ``place_nut`` (``k`` = 4): held by both pads, the nut
    touching the tray floor sets it, carried more than 1 cm above the floor clears it (see :func:`tetris_after_physics`)."""
    if k < 4 or not kit_holds(i, site_xmat, sensordata, ids, True):
        return
    if sensordata[i, ids[K_FLOOR_NUT]] > 0:
        task[i, PLACED] = 1.0
    elif xpos[i, ids[K_NUT], 2] - xpos[i, ids[K_TRAY], 2] - consts[3] - consts[4] > 0.01:
        task[i, PLACED] = 0.0


@njit(f"void({I1}, {F2}, {R3}, {R3}, {R3}, {R3}, {I1})", cache=True)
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
    return staged(k, num_stages, sensor_progress(kind, k, i, *args))


@njit(f"void(int64, int64, int64, {R3}, {R3}, {R2}, {F2}, {I1}, {R1})", cache=True)
def sensor_after_physics(kind, k, i, xpos, site_xmat, sensordata, task, ids, consts) -> None:
    """The set-down latch of env row ``i`` of the task ``kind`` (:func:`tetris_after_physics`, :func:`kit_after_physics`)."""
    if kind == TETRIS:
        tetris_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts)
    else:
        kit_after_physics(k, i, xpos, site_xmat, sensordata, task, ids, consts)


@njit(f"void(int64, {I1}, {F2}, {R2}, {R3}, {R3}, {R3}, {R3}, {I1})", cache=True)
def sensor_task_obs(kind, rows, out, qvel, xpos, xquat, mocap_pos, mocap_quat, ids) -> None:
    """The task observation terms of the task ``kind`` (:func:`tetris_task_obs`, :func:`kit_task_obs`)."""
    if kind == TETRIS:
        tetris_task_obs(rows, out, qvel, xpos, xquat, mocap_pos, mocap_quat, ids)
    else:
        kit_task_obs(rows, out, xpos, xquat, mocap_pos, mocap_quat, ids)


@njit(
    f"void(int64, {I1}, int64[:], int64[:], int64, {W3}, int64[:], {R2}, {R2}, {R3}, {R3}, "
    f"{R3}, {R3}, {R3}, {R3}, {R3}, {R2}, {F2}, {I1}, {R1}, int64[:], boolean[:], float64[:])",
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
        unstable[r] = row_diverged(i, r, seen, warning, kinds, qpos, qvel, mocap_pos)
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
