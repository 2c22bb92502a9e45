"""The ABB family's hooks for the batched vector env: controller and arm observation over a shard's envs.

What runs as array operations over the shard's n envs: the tool-target update and its workspace clip,
the joint-speed and joint-range clips, the jaw's rate limit, writing the controls straight into the
shard's physics rows (no per-env state copy), and the 24 arm terms of the state observation (read from
the batch's bound fields). The IK's matrix products run stacked too; what stays per env: the Jacobian and the two 6x6
Cholesky solves of the IK (MuJoCo C calls on the env's own data), the yaw trigonometry and the task's
own observation terms.

Exactness: every array operation here is the elementwise IEEE twin of the per-env float code in
``robot.py`` / ``base.py`` (same operations in the same order; transcendental functions stay on
``math`` per env, since numpy's vector kernels may round differently), so a batched env's step equals a
single env's bit for bit; ``tests/envs/test_vector.py`` checks it over episodes and resets.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from stagegym.envs.abb.robot import FINGER_TRAVEL, HOME_QPOS, _index
from stagegym.envs.vector import BatchedHooks

#: shards of fewer envs run the per-env hooks: below about 4 envs the array calls cost more than they save
#: (microseconds per env, Push a Ball: vectorised controller 37 / 28 / 20 / 18 at 1 / 2 / 4 / 16 envs,
#: per-env 20-24; observation 18 / 10 / 7 / 4 against 6-8)
VECTOR_FROM = 4

if TYPE_CHECKING:
    from stagegym.envs.abb.base import AbbDeskEnv
    from stagegym.sim.batched import PhysicsShard


class AbbBatchedHooks(BatchedHooks):
    """Vectorised controller and arm observation of :class:`~stagegym.envs.abb.base.AbbDeskEnv` envs."""

    def __init__(self, envs: list[AbbDeskEnv]) -> None:
        super().__init__(envs)
        arm = envs[0].arm
        h = arm.h
        self.control = envs[0].control
        self._qs, self._cs, self._ds = _index(h.qpos), _index(h.ctrl), _index(h.dof)
        self._fingers = h.finger_qpos
        self._tcp = h.tcp
        self._grip = h.gripper_ctrl
        self._low, self._high = h.low, h.high
        self._max_dq, self._neg_max_dq = arm.max_dq, -arm.max_dq
        self._step, self._lead, self._yaw_step = arm.pos_step, arm.max_lead, arm.yaw_step
        self._joint_step, self._jaw_step = arm.joint_step, arm.jaw_step
        self._ws_low, self._ws_high = arm.workspace_low, arm.workspace_high
        self._task_damping, self._proj_damping, self._null_gain = arm._task_damping, arm._proj_damping, arm.null_gain

    _per_env = False

    def bind(self, shard: PhysicsShard) -> None:
        super().bind(shard)
        b = shard.batch
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._site_xpos, self._site_xmat = b.bind("site_xpos"), b.bind("site_xmat")

    def close(self) -> None:
        super().close()
        self._qpos = self._qvel = self._ctrl = self._site_xpos = self._site_xmat = None

    def apply_actions(self, ids: np.ndarray, actions: np.ndarray) -> None:
        self._per_env = len(ids) < VECTOR_FROM
        if self._per_env:  # a few envs: the array calls cost more than the per-env float code (measured)
            super().apply_actions(ids, actions)
            return
        envs = self.envs
        q = self._qpos[ids, self._qs]
        if self.control == "ee":
            tcp = self._site_xpos[ids, self._tcp]
            target = np.array([envs[j].arm.target_pos for j in ids.tolist()])
            lead = np.minimum(np.maximum(target + actions[:, :3] * self._step - tcp, -self._lead), self._lead)
            target = np.minimum(np.maximum(tcp + lead, self._ws_low), self._ws_high)
            yaw = np.array([envs[j].arm.target_yaw for j in ids.tolist()])
            yaw = np.minimum(np.maximum(yaw + actions[:, 3] * self._yaw_step, -math.pi), math.pi).tolist()
            for row, j in enumerate(ids.tolist()):
                arm = envs[j].arm
                arm.target_pos = target[row].copy()
                arm.target_yaw = yaw[row]
            dq = self._ik_step(ids, q, target, yaw)
        else:
            dq = actions[:, :7] * self._joint_step
        np.minimum(np.maximum(dq, self._neg_max_dq), self._max_dq, out=dq)
        dq += q
        ctrl = self._ctrl
        ctrl[ids, self._cs] = np.minimum(np.maximum(dq, self._low), self._high, out=dq)
        jaw = FINGER_TRAVEL * 0.5 * (1.0 - actions[:, -1])
        prev = ctrl[ids, self._grip]
        ctrl[ids, self._grip] = np.minimum(np.maximum(jaw, prev - self._jaw_step), prev + self._jaw_step)

    def _ik_step(self, ids: np.ndarray, q: np.ndarray, target: np.ndarray, yaw: list[float]) -> np.ndarray:
        """:meth:`ArmController._ik_step` of every env ``ids`` at once, the same operations in the same order:
        the Jacobians and the two 6x6 Cholesky solves per env (MuJoCo), everything else on stacked arrays
        (stacked ``matmul`` gives each env's product bit for bit; tests check the whole step)."""
        envs, n = self.envs, len(ids)
        nv = envs[0].model.nv
        jacp, jacr = np.empty((n, 3, nv)), np.empty((n, 3, nv))
        for row, j in enumerate(ids.tolist()):
            env = envs[j]
            mujoco.mj_jacSite(env.model, env.data, jacp[row], jacr[row], self._tcp)
        jac = np.empty((n, 6, 7))
        jac[:, :3] = jacp[:, :, self._ds]
        jac[:, 3:] = jacr[:, :, self._ds]
        r = self._site_xmat[ids, self._tcp].T  # r[k] = entry k of each tool rotation (row-major 3x3)
        c = np.array([math.cos(y) for y in yaw])
        s = np.array([math.sin(y) for y in yaw])
        err = np.empty((n, 6))
        err[:, :3] = target - self._site_xpos[ids, self._tcp]
        err[:, 3] = 0.5 * (-r[5] - (s * r[6] - c * r[7]))
        err[:, 4] = 0.5 * ((c * r[6] + s * r[7]) - -r[2])
        err[:, 5] = 0.5 * ((s * r[0] - c * r[1]) - (c * r[3] + s * r[4]))
        jjt = np.matmul(jac, jac.transpose(0, 2, 1))
        chol = jjt + self._task_damping
        x = np.empty((n, 6))
        for row in range(n):
            mujoco.mju_cholFactor(chol[row], 0.0)
            mujoco.mju_cholSolve(x[row], chol[row], err[row])
        null = HOME_QPOS - q
        null *= self._null_gain
        jnull = np.matmul(jac, null[:, :, None])[:, :, 0]
        chol = jjt + self._proj_damping
        x0 = np.empty((n, 6))
        for row in range(n):
            mujoco.mju_cholFactor(chol[row], 0.0)
            mujoco.mju_cholSolve(x0[row], chol[row], np.ascontiguousarray(jnull[row]))
        x -= x0
        out = np.matmul(jac.transpose(0, 2, 1), x[:, :, None])[:, :, 0]
        out += null
        return out

    def push(self, ids: np.ndarray) -> None:
        """Nothing to copy when :meth:`apply_actions` wrote the controls into the shard's rows."""
        if self._per_env:
            super().push(ids)

    def state_obs(self, ids: np.ndarray, out: np.ndarray) -> None:
        if len(ids) < VECTOR_FROM:
            super().state_obs(ids, out)
            return
        envs = self.envs
        n = len(ids)
        buf = np.empty((n, out.shape[1]), dtype=np.float64)
        buf[:, 0:7] = self._qpos[ids, self._qs]
        buf[:, 7:14] = self._qvel[ids, self._ds]
        fingers = self._qpos[ids][:, self._fingers]
        buf[:, 14] = fingers[:, 0] + fingers[:, 1]
        tcp = self._site_xpos[ids, self._tcp]
        buf[:, 15:18] = tcp
        mats = self._site_xmat[ids, self._tcp].tolist()
        yaws = [math.atan2(m[3], m[0]) for m in mats]
        buf[:, 18] = [math.sin(y) for y in yaws]
        buf[:, 19] = [math.cos(y) for y in yaws]
        if self.control == "ee":
            from stagegym.envs.abb.base import wrap_angle

            arms = [envs[j].arm for j in ids.tolist()]
            buf[:, 20:23] = np.array([a.target_pos for a in arms]) - tcp
            buf[:, 23] = [wrap_angle(a.target_yaw - y) for a, y in zip(arms, yaws)]
        else:
            buf[:, 20:24] = 0.0
        for row, j in enumerate(ids.tolist()):
            envs[j]._task_obs_into(buf[row, 24:])
        out[:] = buf.astype(np.float32)
