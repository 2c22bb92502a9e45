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
        # Runs every env step: kept to a few vectorised operations.
        d, h = self.data, self.h
        q = d.qpos[h.qpos]
        if self.control == "ee":
            tcp = d.site_xpos[h.tcp]
            lead = np.minimum(np.maximum(self.target_pos + action[:3] * self.pos_step - tcp, -self.max_lead), self.max_lead)
            self.target_pos = np.minimum(np.maximum(tcp + lead, self.workspace_low), self.workspace_high)
            self.target_yaw = min(max(self.target_yaw + float(action[3]) * self.yaw_step, -math.pi), math.pi)
            dq = self._ik_step(q)
        else:
            dq = action[:7] * self.joint_step
        dq = np.minimum(np.maximum(dq, -self.max_dq), self.max_dq)
        d.ctrl[h.ctrl] = np.minimum(np.maximum(q + dq, h.low), h.high)
        # The servo gripper moves its jaws at a bounded speed; snapping them open would fling a
        # squeezed object.
        jaw = FINGER_TRAVEL * 0.5 * (1.0 - float(action[-1]))
        prev = float(d.ctrl[h.gripper_ctrl])
        d.ctrl[h.gripper_ctrl] = min(max(jaw, prev - self.jaw_step), prev + self.jaw_step)

    def _ik_step(self, q: np.ndarray) -> np.ndarray:
        d, h = self.data, self.h
        mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, h.tcp)
        jac = self._jac
        jac[:3] = self._jacp[:, h.dof]
        jac[3:] = self._jacr[:, h.dof]
        err = self._err
        err[:3] = self.target_pos - d.site_xpos[h.tcp]
        # Rotation error: the axis-angle w with goal = exp([w]x) rot, read off the skew part of
        # goal @ rot.T; the goal is the tool pointing down, turned by target_yaw (Rz(yaw) @ R_DOWN).
        c, s = math.cos(self.target_yaw), math.sin(self.target_yaw)
        self._goal[0, 0], self._goal[0, 1], self._goal[1, 0], self._goal[1, 1] = c, s, s, -c
        m = self._goal @ d.site_xmat[h.tcp].reshape(3, 3).T
        err[3] = 0.5 * (m[2, 1] - m[1, 2])
        err[4] = 0.5 * (m[0, 2] - m[2, 0])
        err[5] = 0.5 * (m[1, 0] - m[0, 1])
        # Damped least squares for the tool; a null-space pull towards home projected with the
        # (almost) exact pseudo-inverse, so that it never disturbs the tool (a damped projector
        # leaks and leaves a steady tool error of millimetres). MuJoCo's Cholesky on preallocated
        # buffers: about a tenth of the cost of np.linalg.solve at this size.
        jjt, chol = self._jjt, self._chol
        np.matmul(jac, jac.T, out=jjt)
        np.add(jjt, self._task_damping, out=chol)
        mujoco.mju_cholFactor(chol, 0.0)
        mujoco.mju_cholSolve(self._x, chol, err)
        null = self.null_gain * (HOME_QPOS - q)
        np.matmul(jac, null, out=self._jnull)
        np.add(jjt, self._proj_damping, out=chol)
        mujoco.mju_cholFactor(chol, 0.0)
        mujoco.mju_cholSolve(self._x0, chol, self._jnull)
        return jac.T @ (self._x - self._x0) + null

    # ---------------------------------------------------------------- state
    def extra_state(self) -> np.ndarray:
        return np.concatenate([self.target_pos, [self.target_yaw]])

    def set_extra_state(self, extra: np.ndarray) -> None:
        self.target_pos = np.array(extra[:3], dtype=np.float64)
        self.target_yaw = float(extra[3])
