"""The ABB YuMi single arm: composition into a scene and its Cartesian / joint controller."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from stagegym.envs.abb.kernels import arm_apply, arm_obs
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

    The work of a step is one compiled call (``stagegym.envs.abb.kernels.arm_apply``). The gains below are
    read when the controller is made (they become the kernel's arguments): change them on a subclass.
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
        #: the controller's memory, one row: tool target x, y, z and yaw (the batched vector env rebinds it to a
        #: row of its own array, :meth:`use_state_row`)
        self._target = np.zeros((1, 4))
        self._row = np.zeros(1, dtype=np.int64)
        self._fingers = tuple(int(i) for i in self.h.finger_qpos)
        h = self.h
        jnt = np.array([model.joint(n).id for n in ARM_JOINTS], dtype=np.int64)
        ids = np.zeros((3, 8), dtype=np.int64)
        ids[0, :7], ids[1, :7], ids[2, :7] = h.qpos, h.ctrl, jnt
        ids[0, 7], ids[1, 7] = h.tcp, h.gripper_ctrl
        consts = np.zeros((7, 7))
        consts[0], consts[1], consts[2], consts[3] = h.low, h.high, self.max_dq, HOME_QPOS
        consts[4, :3], consts[5, :3], consts[5, 3] = self.workspace_low, self.workspace_high, FINGER_TRAVEL
        consts[6] = (self.pos_step, self.max_lead, self.yaw_step, self.joint_step, self.jaw_step, self.damping, self.null_gain)
        #: the controller kernel's arguments after the data arrays (see stagegym.envs.abb.kernels.arm_apply)
        self.kernel_args = (ids, consts)
        self.ee = control == "ee"
        self.obs_args = (
            np.asarray(h.qpos, dtype=np.int64),
            np.asarray(h.dof, dtype=np.int64),
            np.asarray(h.finger_qpos, dtype=np.int64),
            int(h.tcp),
            int(h.gripper_ctrl),
        )
        # one-row views of the data (an MjData never moves its arrays)
        d = data
        self._data_rows = (d.qpos[None], d.ctrl[None], d.site_xpos[None], d.site_xmat[None], d.xanchor[None], d.xaxis[None])
        self._obs_rows = (d.qpos[None], d.qvel[None], d.ctrl[None], d.site_xpos[None], d.site_xmat[None])
        self._bind_args()

    def _bind_args(self) -> None:
        """The kernels' arguments after the action (or the output), made once: they all stay put."""
        self._apply_args = (self.ee, *self._data_rows, self._target, *self.kernel_args)
        self._obs_args = (self.ee, *self._obs_rows, self._target, *self.obs_args)

    @property
    def target_pos(self) -> np.ndarray:
        """The tool target position (a copy; assign to change it)."""
        return self._target[0, :3].copy()

    @target_pos.setter
    def target_pos(self, value: np.ndarray) -> None:
        self._target[0, :3] = value

    @property
    def target_yaw(self) -> float:
        return float(self._target[0, 3])

    @target_yaw.setter
    def target_yaw(self, value: float) -> None:
        self._target[0, 3] = value

    def use_state_row(self, row: np.ndarray) -> None:
        """Keep the controller's memory in ``row`` (a (1, 4) view of a batch's array) from now on."""
        row[:] = self._target
        self._target = row
        self._bind_args()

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
        q, (left, right) = self.data.qpos, self._fingers
        return float(q[left] + q[right])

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
        """Turn a validated float64 action into the arm's 8 controls (one compiled call, ``arm_apply``)."""
        arm_apply(self._row, action[None], *self._apply_args)

    def obs_into(self, out: np.ndarray) -> None:
        """The 25 arm terms of the state observation into ``out`` (a (1, n >= 25) float64 view)."""
        arm_obs(self._row, out, *self._obs_args)

    # ---------------------------------------------------------------- state
    def extra_state(self) -> np.ndarray:
        return self._target[0].copy()

    def set_extra_state(self, extra: np.ndarray) -> None:
        self._target[0] = extra[:4]
