"""AbbDeskEnv: the single-arm ABB YuMi at a desk, shared by the Tetris, Kit Assembly and Push a Ball tasks."""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from stagegym.envs.abb import sensor_kernels as K
from stagegym.envs.abb.robot import FINGER_PADS, FINGER_TRAVEL, HOME_QPOS, ArmController, attach_arm
from stagegym.envs.base import StageEnv
from stagegym.sim.assets import load_spec
from stagegym.sim.kernels import pinch, touching
from stagegym.spec import Stage, TaskSpec

CONTROL_MODES: tuple[str, ...] = ("ee", "joint")
#: cameras of the desk scene: third-person over the desk (default, as in the papers' videos), wrist, top
CAMERAS: tuple[str, ...] = ("desk_cam", "yumi/wrist_cam", "top_cam")
PROP_CONTYPE, PROP_CONAFFINITY = 1, 3


def desk_task(name: str, stages: tuple[Stage, ...], max_episode_steps: int) -> TaskSpec:
    """The TaskSpec of an ABB desk task: what all three share (robot, 20 Hz, cameras, source paper)."""
    return TaskSpec(
        name=name,
        robot="abb_yumi",
        stages=stages,
        max_episode_steps=max_episode_steps,
        control_hz=20.0,
        cameras=CAMERAS,
        presentation_camera="desk_cam",
        paper="BODA (000)",
    )  # props collide with the world, each other and the arm


def quat_yaw(quat: np.ndarray) -> float:
    """Rotation about world z of a (w, x, y, z) quaternion (on floats: it runs in every step's checks)."""
    w, x, y, z = quat.tolist() if isinstance(quat, np.ndarray) else quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def wrap_angle(a: float, period: float = 2 * np.pi) -> float:
    """Wrap to [-period/2, period/2)."""
    return float((a + period / 2) % period - period / 2)


#: contacts each pad's contact sensor holds (with their normals): MuJoCo's box-box collider makes at most 8 contacts a
#: pair of boxes, and a pad reaches at most four boxes of an object at once (the T's four cells; the tray's tab, two
#: walls and floor), so 32 hold them all; the most seen on one pad was 8 (Tetris, 10,150 steps of experts, mistake
#: modes, noisy experts and random actions) and 6 (Kit Assembly, 10,373 steps). A contact past the slots would be
#: missed by the pinch check (tests assert that none was)
PAD_SLOTS = 32
_FOUND, _NORMAL = 1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND), 1 << int(mujoco.mjtConDataField.mjCONDATA_NORMAL)


def add_contact_sensor(spec: mujoco.MjSpec, name: str, geom: str, body: str, *, normals: bool) -> None:
    """A contact sensor of ``geom`` against every geom of ``body``: the number of such contacts, and with
    ``normals`` the normal of each of the first :data:`PAD_SLOTS` (in the contact list's order; ``sensordata`` at
    the sensor's address holds ``found, nx, ny, nz`` per slot). The stage checks that read it (compiled kernels)
    run on the rows of a ``mujoco.batch`` too, which binds ``sensordata`` for all its envs but not the contact list."""
    sensor = spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=mujoco.mjtObj.mjOBJ_GEOM,
        objname=geom,
        reftype=mujoco.mjtObj.mjOBJ_BODY,
        refname=body,
    )
    sensor.intprm[:3] = (_FOUND | _NORMAL, 0, PAD_SLOTS) if normals else (_FOUND, 0, 1)  # fields, no reduction, slots


def add_target_marker(spec: mujoco.MjSpec, name: str, boxes: list[tuple[tuple[float, ...], tuple[float, ...]]], rgba) -> None:
    """A mocap body of flat, non-colliding boxes drawn on the desk (a target outline or spot).

    Being mocap, its pose is part of the physics state, so get_state/set_state carry it.
    """
    body = spec.worldbody.add_body(name=name, mocap=True, pos=[0.4, 0.0, 0.0])
    for i, (pos, size) in enumerate(boxes):
        body.add_geom(
            name=f"{name}_{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=list(pos),
            size=list(size),
            rgba=list(rgba),
            contype=0,
            conaffinity=0,
            group=2,
        )


class AbbDeskEnv(StageEnv):
    """The ABB YuMi single arm (IRB 14050 kinematics, parallel-jaw gripper) at a desk.

    Action (``control="ee"``, default): Box(-1, 1, (5,)) = tool ``[dx, dy, dz, dyaw, grip]``;
    each unit moves the tool target 2 cm / 0.12 rad per step; grip -1 open, +1 closed.
    (``control="joint"``): Box(-1, 1, (8,)) = 7 joint target deltas (0.08 rad per unit) + grip.

    State observation: arm joint positions (7) and velocities (7), jaw opening (1), tool position (3),
    tool yaw as sin/cos (2), the controller's tool target relative to the tool (3 + 1 for yaw; zero
    with ``control="joint"``), the jaw target relative to the jaw opening (1; the servo gripper's
    commanded opening moves at a bounded speed and a closed hand stops at what it holds), then the
    task's own terms (see the task class). The target offsets are the controller's memory: with them
    the observation is Markov (the same observation and action give the same next observation), which
    inverse-dynamics and model-based learners rely on. The jaw target term also tells a hand that
    pinches an object (negative: the commanded opening is below the one the object allows) from an
    empty closed hand (zero), which a 64x64 camera frame does not show.
    """

    proprio_dim = 25
    #: the state terms that say what the hand holds: jaw opening and jaw target relative to it
    grip_terms = (14, 24)

    def __init__(self, *, control: str = "ee", **kwargs: Any) -> None:
        """``control``: ``"ee"`` (tool deltas, default) or ``"joint"``; ``kwargs``: :class:`StageEnv`'s."""
        if control not in CONTROL_MODES:
            raise ValueError(f"{self.task.env_id}: control={control!r} is not one of {CONTROL_MODES}.")
        self.control = control
        super().__init__(**kwargs)
        self.arm = ArmController(self.model, self.data, control, 1.0 / self.task.control_hz)
        self._pad_ids = np.array([self.model.geom(n).id for n in FINGER_PADS])
        self._desk_id = self.model.geom("desk_top").id
        self._masks: dict[bytes, np.ndarray] = {}
        self._pad_mask_left, self._pad_mask_right = self._mask(self._pad_ids[:1]), self._mask(self._pad_ids[1:])
        self._obs_buf = np.zeros(self._state_dim())
        self._obs_rows = self._obs_buf[None]
        self._task_out = self._obs_buf[self.proprio_dim :]
        self._grasp_memo: tuple[int, np.ndarray | None, bool] = (-1, None, False)
        self._bind_task()

    # ---------------------------------------------------------------- task hooks
    @abstractmethod
    def _add_props(self, spec: mujoco.MjSpec) -> None:
        """Add the task's objects and target markers to the scene spec."""

    @abstractmethod
    def _bind_task(self) -> None:
        """Look up the task's model ids by name (called once after compiling)."""

    @abstractmethod
    def _reset_task(self, rng: np.random.Generator) -> None:
        """Randomise the props and targets (qpos / mocap poses)."""

    @abstractmethod
    def _task_obs(self) -> np.ndarray: ...

    task_obs_dim: int = 0

    # ---------------------------------------------------------------- StageEnv hooks
    @classmethod
    def _batched_hooks(cls) -> type:
        from stagegym.envs.abb.batched import AbbBatchedHooks  # imports the vector env: only when batched

        return AbbBatchedHooks

    def _family_kwargs(self) -> dict[str, Any]:
        return {"control": self.control}

    def _build_model(self) -> mujoco.MjModel:
        spec = load_spec("abb/desk.xml")
        attach_arm(spec)
        self._add_props(spec)
        return spec.compile()

    def _make_action_space(self) -> spaces.Box:
        dim = 5 if self.control == "ee" else 8
        return spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)

    def _state_dim(self) -> int:
        return self.proprio_dim + self.task_obs_dim

    def _reset_sim(self, rng: np.random.Generator) -> None:
        h = self.arm.h
        self.data.qpos[h.qpos] = HOME_QPOS + rng.uniform(-0.03, 0.03, size=7)
        self.data.qpos[h.finger_qpos] = FINGER_TRAVEL
        self._reset_task(rng)
        mujoco.mj_forward(self.model, self.data)
        self.arm.reset()

    def _apply_action(self, action: np.ndarray) -> None:
        self.arm.apply(action)

    def _state_obs(self) -> np.ndarray:
        self.arm.obs_into(self._obs_rows)  # the buffer is filled in place: this runs every step
        self._task_obs_into(self._task_out)
        return self._obs_buf.astype(np.float32)

    def _task_obs_into(self, out: np.ndarray) -> None:
        """Write the task's observation terms into ``out`` (a task may override this to skip the copies)."""
        out[:] = self._task_obs()

    def _extra_state(self) -> np.ndarray:
        return np.concatenate([self.arm.extra_state(), self._task_extra_state()])

    def _set_extra_state(self, extra: np.ndarray) -> None:
        self.arm.set_extra_state(extra[:4])
        self._set_task_extra_state(extra[4:])

    def _task_extra_state(self) -> np.ndarray:
        return np.zeros(0)

    def _set_task_extra_state(self, extra: np.ndarray) -> None:
        del extra

    # ---------------------------------------------------------------- physical queries
    def _mask(self, geoms: np.ndarray) -> np.ndarray:
        """Boolean mask over all geoms for a set of geom ids (cached: contact tests run every step)."""
        key = geoms.tobytes()
        mask = self._masks.get(key)
        if mask is None:
            mask = np.zeros(self.model.ngeom, dtype=bool)
            mask[geoms] = True
            self._masks[key] = mask
        return mask

    def _touching(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> bool:
        """Whether any geom of ``geoms_a`` is in contact with any geom of ``geoms_b``."""
        if self.data.ncon == 0:
            return False
        return touching(self.data.contact.geom, self._mask(geoms_a), self._mask(geoms_b))

    def _grasped(self, geoms: np.ndarray) -> bool:
        """A two-sided pinch: each jaw presses on the object with its inner face.

        Both pads must touch the object with contact normals along the closing axis, so resting
        the open jaws on top of an object, or pushing it with one finger, is not a grasp.
        Memoised per physics state. (The stage checks of Tetris and Kit Assembly run the same test in
        their kernels, on contact sensors; this is the scripted experts' and the tests' way to ask.)
        """
        tick, memo_geoms, hit = self._grasp_memo
        if tick == self._tick and memo_geoms is geoms:  # the same array object, asked again this state
            return hit
        hit = self._pinch(geoms)
        self._grasp_memo = (self._tick, geoms, hit)
        return hit

    def _pinch(self, geoms: np.ndarray) -> bool:
        d = self.data
        if d.ncon == 0:
            return False
        contact = d.contact
        m = d.site_xmat[self.arm.h.tcp]  # the closing axis: column 0 of the row-major tool rotation
        return pinch(contact.geom, contact.frame, self._mask(geoms), self._pad_mask_left, self._pad_mask_right, m[0], m[3], m[6], K.PINCH_COS)

    def _on_desk(self, geoms: np.ndarray) -> bool:
        return self._touching(np.array([self._desk_id]), geoms)

    def _point_on(self, body: int, local: tuple[float, float, float]) -> tuple[float, float, float]:
        """World position of a point given in ``body``'s frame, on floats (stage checks run every step)."""
        x, y, z = self.data.xpos[body].tolist()
        m = self.data.xmat[body].tolist()  # row-major 3x3
        u, v, w = local
        return (x + m[0] * u + m[1] * v + m[2] * w, y + m[3] * u + m[4] * v + m[5] * w, z + m[6] * u + m[7] * v + m[8] * w)

    def _tcp(self) -> list[float]:
        """The tool position as floats."""
        return self.data.site_xpos[self.arm.h.tcp].tolist()

    def _body_geoms(self, body: str) -> np.ndarray:
        bid = self.model.body(body).id
        return np.flatnonzero(self.model.geom_bodyid == bid)

    def expert(self, noise: float = 0.0, mistake: str | None = None, seed: int | None = None):
        """A scripted expert for this task; see the task's ``Expert`` class for the mistake modes."""
        return self.Expert(self, noise=noise, mistake=mistake, seed=seed)

    Expert: type


class SensorStageEnv(AbbDeskEnv):
    """An ABB task whose stage checks read contact sensors of its model (:func:`add_contact_sensor`) in compiled
    kernels (``sensor_kernels.sensor_*``), with one set-down latch as its episode state: Tetris and Kit Assembly.

    The single env runs the kernels on one-row views of its ``MjData``; the batched vector env and the planners'
    twins (``batched.SensorTrackedHooks``) run the same machine code over the rows of a ``mujoco.batch``, which
    binds ``sensordata`` for all its envs (it does not bind MuJoCo's contact list), so both track stages bit for
    bit. A subclass names its kernels' ``sensor_kind`` (``sensor_kernels.TETRIS``, ``sensor_kernels.KIT``) and, from its
    ``_bind_task``, calls :meth:`_bind_sensor_stages` with the ids and constants they read.
    """

    sensor_kind: int

    @classmethod
    def _batched_hooks(cls) -> type:
        from stagegym.envs.abb.batched import SensorTrackedHooks  # imports the vector env: only when batched

        return SensorTrackedHooks

    #: the ``MjData`` fields the stage kernels read, in the kernels' order
    STAGE_FIELDS = ("qvel", "xpos", "xquat", "xmat", "mocap_pos", "mocap_quat", "site_xpos", "site_xmat", "sensordata")
    #: the fields the task observation kernel reads (``sensor_kernels.sensor_task_obs``)
    TASK_OBS_FIELDS = ("qvel", "xpos", "xquat", "mocap_pos", "mocap_quat")

    def _bind_sensor_stages(self, ids: np.ndarray, consts: np.ndarray, pinches: dict[int, tuple[int, int]]) -> None:
        """Bind the kernels' arguments: ``ids`` and ``consts`` (the task's slots in ``kernels``), and for the pinch
        check (``_grasped``) the sensor addresses of the left and right pad for each object, keyed by the ``id`` of
        the object's geom array."""
        d = self.data
        self._stage_ids, self._stage_consts, self._pinch_sensors = ids, consts, pinches
        #: a subclass with its own shaping gets the potential from it (StageEnv's), not from the kernel
        self._own_progress = type(self)._stage_progress is not SensorStageEnv._stage_progress
        self._stage_rows = tuple(getattr(d, f)[None] for f in self.STAGE_FIELDS)
        self._task_obs_args = (*(getattr(d, f)[None] for f in self.TASK_OBS_FIELDS), ids)
        self._task_out_rows, self._row0 = self._task_out[None], np.zeros(1, dtype=np.int64)
        self.use_task_row(np.zeros((1, 1)))

    def use_task_row(self, row: np.ndarray) -> None:
        """Keep the episode's state (the set-down latch) in ``row``, a (1, 1) array (the batched vector env passes
        a row of its own array; the value moves along)."""
        old = self.__dict__.get("_task_row")
        if old is not None:
            row[:] = old
        self._task_row = row
        d, ids, consts = self.data, self._stage_ids, self._stage_consts
        self._stage_args = (*self._stage_rows, row, ids, consts)
        self._latch_args = (d.xpos[None], d.site_xmat[None], d.sensordata[None], row, ids, consts)

    @property
    def _placed(self) -> bool:
        """Whether the object was set down while held (the latch of the last stage)."""
        return bool(self._task_row[0, K.PLACED] > 0.5)

    @_placed.setter
    def _placed(self, placed: bool) -> None:
        self._task_row[0, K.PLACED] = 1.0 if placed else 0.0

    def _task_extra_state(self) -> np.ndarray:
        return np.array([float(self._placed)])

    def _set_task_extra_state(self, extra: np.ndarray) -> None:
        self._placed = bool(extra[0] > 0.5)

    def _task_obs(self) -> np.ndarray:
        out = np.empty(self.task_obs_dim)
        self._task_obs_into(out)
        return out

    def _task_obs_into(self, out: np.ndarray) -> None:
        rows = self._task_out_rows if out is self._task_out else out[None]
        K.sensor_task_obs(self.sensor_kind, self._row0, rows, *self._task_obs_args)

    # These run every step: compiled kernels on one-row views of the data, the very code the batched vector env
    # runs on the rows of its batch (sensor_kernels.sensor_track).
    def _pinch(self, geoms: np.ndarray) -> bool:
        pads = self._pinch_sensors.get(id(geoms))
        if pads is None:
            return super()._pinch(geoms)
        d = self.data
        return K.pads_hold(0, d.site_xmat[None], d.sensordata[None], self.arm.h.tcp, pads[0], pads[1], PAD_SLOTS)

    def _after_physics(self) -> None:
        K.sensor_after_physics(self.sensor_kind, self._stage, 0, *self._latch_args)

    def _stage_predicate(self, stage: int) -> bool:
        return K.sensor_predicate(self.sensor_kind, stage, 0, *self._stage_args)

    def _stage_progress(self, stage: int) -> float:
        return K.sensor_progress(self.sensor_kind, stage, 0, *self._stage_args)

    def _compute_potential(self) -> float:
        if self._own_progress:
            return super()._compute_potential()
        return K.sensor_potential(self.sensor_kind, self._stage, self._num_stages, 0, *self._stage_args)
