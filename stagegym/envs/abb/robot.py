"""The ABB YuMi single arm: composition into a scene and its Cartesian / joint controller."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from stagegym.sim.assets import load_spec

#: Names of the arm's elements in a composed scene carry this prefix.
PREFIX = "yumi/"
ARM_JOINTS: tuple[str, ...] = tuple(f"{PREFIX}joint_{i}" for i in range(1, 8))
ARM_ACTUATORS: tuple[str, ...] = tuple(f"{PREFIX}act_joint_{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, str] = (f"{PREFIX}finger_left_joint", f"{PREFIX}finger_right_joint")
FINGER_PADS: tuple[str, str] = (f"{PREFIX}finger_left_pad", f"{PREFIX}finger_right_pad")
GRIPPER_ACTUATOR = f"{PREFIX}act_gripper"
TCP_SITE = f"{PREFIX}tcp"
FINGER_TRAVEL = 0.025  # m per jaw, 0-50 mm opening

#: Published joint speed limits (rad/s), chain order 1..7.
JOINT_SPEED_LIMITS = np.array([3.14159, 3.14159, 3.14159, 3.14159, 6.98132, 6.98132, 6.98132])

#: Home posture: tool pointing straight down 0.18 m above the desk at (0.33, 0, 0), elbow up.
#: Found once with the DLS solver below from a hand-picked elbow-up seed (see tests/test_abb_robot.py).
HOME_QPOS = np.array([2.043, -1.3725, -1.5572, 0.5352, -1.3929, 1.4817, -2.1408])

#: Rotation that points the gripper's approach axis (+z) down with its closing axis (+x) along world x.
R_DOWN = np.diag([1.0, -1.0, -1.0])


def attach_arm(scene: mujoco.MjSpec, pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    """Attach the packaged YuMi arm to ``scene`` with its base at ``pos`` (on the desk top)."""
    arm = load_spec("abb/yumi_arm.xml")
    frame = scene.worldbody.add_frame(pos=list(pos))
    scene.attach(arm, prefix=PREFIX, frame=frame)


def _index(ids: np.ndarray) -> slice | np.ndarray:
    """A slice for consecutive ids (a view, no copy on read or write), else the ids themselves."""
    ids = np.asarray(ids)
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class ArmHandles:
    """Model indices of the arm, looked up by name once."""

    qpos: np.ndarray
    dof: np.ndarray
    ctrl: np.ndarray
    finger_qpos: np.ndarray
    gripper_ctrl: int
    tcp: int
    low: np.ndarray
    high: np.ndarray

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> ArmHandles:
        joints = [model.joint(n) for n in ARM_JOINTS]
        return cls(
            qpos=np.array([j.qposadr[0] for j in joints]),
            dof=np.array([j.dofadr[0] for j in joints]),
            ctrl=np.array([model.actuator(n).id for n in ARM_ACTUATORS]),
            finger_qpos=np.array([model.joint(n).qposadr[0] for n in FINGER_JOINTS]),
            gripper_ctrl=model.actuator(GRIPPER_ACTUATOR).id,
            tcp=model.site(TCP_SITE).id,
            low=np.array([j.range[0] for j in joints]),
            high=np.array([j.range[1] for j in joints]),
        )


class ArmController:
    """Joint-position servo targets from Cartesian or joint-space commands.

    ``control="ee"``: the action is ``[dx, dy, dz, dyaw, grip]`` in [-1, 1]; the first four move a
    tool target (position and yaw about the vertical, tool pointing down) by at most ``pos_step``
    metres and ``yaw_step`` radians per control step, and one damped-least-squares step of
    inverse kinematics turns the tool error into joint targets, with a null-space pull towards the
    home posture to use the 7th DoF. ``control="joint"``: ``[dq1..dq7, grip]``, joint target
    deltas of at most ``joint_step`` rad. In both, ``grip`` -1 opens the jaws fully and +1 closes.
    Joint targets respect the published joint ranges and speed limits.
    """

    pos_step = 0.02
    yaw_step = 0.12
    joint_step = 0.08
    jaw_step = 0.004  # m per control step per jaw (80 mm/s at 20 Hz)
    max_lead = 0.04  # the tool target never runs further than this ahead of the tool
    damping = 0.05
    null_gain = 0.2
    workspace_low = np.array([0.12, -0.4, 0.005])
    workspace_high = np.array([0.7, 0.4, 0.4])

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, control: str, control_dt: float) -> None:
        self.model, self.data = model, data
        self.control = control
        self.h = ArmHandles.from_model(model)
        self.max_dq = JOINT_SPEED_LIMITS * control_dt
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._jac = np.zeros((6, 7))
        self._err = np.zeros(6)
        self._jjt, self._chol = np.zeros((6, 6)), np.zeros((6, 6))
        self._x, self._x0, self._jnull = np.zeros(6), np.zeros(6), np.zeros(6)
        self._goal = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        self._task_damping = np.eye(6) * self.damping**2
        self._proj_damping = np.eye(6) * 1e-8
        self._null = np.zeros(7)
        self._views: bool | None = None
        self.target_pos = np.zeros(3)
        self.target_yaw = 0.0

    @property
    def action_dim(self) -> int:
        return 5 if self.control == "ee" else 8

    # ---------------------------------------------------------------- readings
    def tcp_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.h.tcp].copy()

    def tcp_mat(self) -> np.ndarray:
        return self.data.site_xmat[self.h.tcp].reshape(3, 3)

    def tcp_yaw(self) -> float:
        """Yaw of the closing axis in the horizontal plane."""
        m = self.data.site_xmat[self.h.tcp]  # row-major 3x3: the closing axis is column 0
        return math.atan2(m[3], m[0])

    def opening(self) -> float:
        return float(self.data.qpos[self.h.finger_qpos].sum())

    def arm_qpos(self) -> np.ndarray:
        return self.data.qpos[self.h.qpos].copy()

    # ---------------------------------------------------------------- commands
    def reset(self) -> None:
        """Hold the current pose (call after the initial qpos is set and mj_forward ran)."""
        self.target_pos = self.tcp_pos()
        self.target_yaw = self.tcp_yaw()
        self.data.ctrl[self.h.ctrl] = self.arm_qpos()
        self.data.ctrl[self.h.gripper_ctrl] = self.data.qpos[self.h.finger_qpos[0]]

    def apply(self, action: np.ndarray) -> None:
        # Runs every env step (~0.3 ms of physics follow it): scalar math on Python floats where the
        # vectors have 3 or 4 entries, one numpy call per 7-vector, views bound once in _bind_views.
        if self._views is None:
            self._bind_views()
        d = self.data
        q = d.qpos[self._qs]
        if self.control == "ee":
            ax, ay, az, ayaw = action[:4].tolist()
            tx, ty, tz = self._tcp.tolist()
            px, py, pz = self.target_pos.tolist()
            step, lead = self.pos_step, self.max_lead
            (lx, ly, lz), (hx, hy, hz) = self._ws_low, self._ws_high
            self.target_pos = np.array(
                [
                    min(max(tx + min(max(px + ax * step - tx, -lead), lead), lx), hx),
                    min(max(ty + min(max(py + ay * step - ty, -lead), lead), ly), hy),
                    min(max(tz + min(max(pz + az * step - tz, -lead), lead), lz), hz),
                ]
            )
            self.target_yaw = min(max(self.target_yaw + ayaw * self.yaw_step, -math.pi), math.pi)
            dq = self._ik_step(q)
        else:
            dq = action[:7] * self.joint_step
        np.minimum(np.maximum(dq, self._neg_max_dq), self.max_dq, out=dq)
        dq += q
        d.ctrl[self._cs] = np.minimum(np.maximum(dq, self.h.low), self.h.high, out=dq)
        # The servo gripper moves its jaws at a bounded speed; snapping them open would fling a
        # squeezed object.
        jaw = FINGER_TRAVEL * 0.5 * (1.0 - float(action[-1]))
        g = self.h.gripper_ctrl
        prev = float(d.ctrl[g])
        d.ctrl[g] = min(max(jaw, prev - self.jaw_step), prev + self.jaw_step)

    def _bind_views(self) -> None:
        """Views into the data this controller drives (they stay valid: MjData never moves its arrays)."""
        d, h = self.data, self.h
        self._qs, self._cs = _index(h.qpos), _index(h.ctrl)
        self._tcp = d.site_xpos[h.tcp]
        self._tcp_mat = d.site_xmat[h.tcp]
        self._dof = _index(h.dof)
        self._neg_max_dq = -self.max_dq
        self._ws_low, self._ws_high = self.workspace_low.tolist(), self.workspace_high.tolist()
        self._views = True

    def _ik_step(self, q: np.ndarray) -> np.ndarray:
        d, h = self.data, self.h
        mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, h.tcp)
        jac = self._jac
        jac[:3] = self._jacp[:, self._dof]
        jac[3:] = self._jacr[:, self._dof]
        # Position error, then the rotation error: the axis-angle w with goal = exp([w]x) rot, read off
        # the skew part of goal @ rot.T, where the goal is the tool pointing down turned by target_yaw
        # (Rz(yaw) @ R_DOWN = [[c, s, 0], [s, -c, 0], [0, 0, -1]]); only the needed entries are formed.
        tx, ty, tz = self._tcp.tolist()
        gx, gy, gz = self.target_pos.tolist()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._tcp_mat.tolist()
        c, s = math.cos(self.target_yaw), math.sin(self.target_yaw)
        m21, m12 = -r12, s * r20 - c * r21
        m02, m20 = c * r20 + s * r21, -r02
        m10, m01 = s * r00 - c * r01, c * r10 + s * r11
        err = self._err
        err[:] = (gx - tx, gy - ty, gz - tz, 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01))
        # Damped least squares for the tool; a null-space pull towards home projected with the
        # (almost) exact pseudo-inverse, so that it never disturbs the tool (a damped projector
        # leaks and leaves a steady tool error of millimetres). MuJoCo's Cholesky on preallocated
        # buffers: about a tenth of the cost of np.linalg.solve at this size.
        jjt, chol = self._jjt, self._chol
        np.matmul(jac, jac.T, out=jjt)
        np.add(jjt, self._task_damping, out=chol)
        mujoco.mju_cholFactor(chol, 0.0)
        mujoco.mju_cholSolve(self._x, chol, err)
        null = self._null
        np.subtract(HOME_QPOS, q, out=null)
        null *= self.null_gain
        np.matmul(jac, null, out=self._jnull)
        np.add(jjt, self._proj_damping, out=chol)
        mujoco.mju_cholFactor(chol, 0.0)
        mujoco.mju_cholSolve(self._x0, chol, self._jnull)
        x = self._x
        x -= self._x0
        out = jac.T @ x
        out += null
        return out

    # ---------------------------------------------------------------- state
    def extra_state(self) -> np.ndarray:
        return np.concatenate([self.target_pos, [self.target_yaw]])

    def set_extra_state(self, extra: np.ndarray) -> None:
        self.target_pos = np.array(extra[:3], dtype=np.float64)
        self.target_yaw = float(extra[3])
