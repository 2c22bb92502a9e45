"""NextageEnv: the Kawada Nextage Open dual-arm robot at a table with a cloth, and its arm IK."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from stagegym.envs.base import StageEnv
from stagegym.envs.nextage.cloth import DRAW_SIZE, SHEET_Z, Cloth, add_cloth, cloth_choices
from stagegym.sim.assets import load_spec

CAMERAS: tuple[str, ...] = ("head", "top", "front")
ARMS: tuple[str, ...] = ("r", "l")
ARM_JOINTS: tuple[str, ...] = tuple(f"{side}ARM_JOINT{k}" for side in "RL" for k in range(6))
#: the init pose (rad) of each arm's six joints: forearm forward, hand pointing down at the table
HOME_R = np.array([0.0, -0.35, -1.75, 0.0, 0.55, 0.0])
HOME = np.concatenate([HOME_R, HOME_R * np.array([-1, 1, 1, -1, 1, -1])])
HEAD_TILT = 0.92  #: head tilted down at the table, rad (with the camera's mount pitch, 67 deg down)
OPEN = 0.045  #: each finger's opening at a fully open hand, m
MAX_DELTA = 0.12  #: largest change of a joint target per control step (1.2 rad/s at 10 Hz), rad
GRASPS: tuple[str, ...] = ("friction", "pinch")
#: the hand's orientation counts this much against its position in the IK (a hand may tilt to reach far)
ROT_WEIGHT = 0.1
PINCH_REACH = 0.025  #: a closing hand pinches the nearest vertex within this distance of its fingertip centre, m
FRICTION_IMPRATIO = 50.0  #: friction grasp: the ratio of frictional to normal constraint impedance (MuJoCo impratio)
FRICTION_TIP = 3.0  #: friction grasp: the fingertips' sliding friction


class NextageEnv(StageEnv):
    """The Nextage Open family: two 6-DoF arms with parallel grippers over a table, a head camera, a cloth.

    ## Action
    Box(-1, 1, (14,)): the 12 arm joints (right arm ``RARM_JOINT0..5``, then left) move their position
    targets by ``a * 0.12`` rad per step (1.2 rad/s at full command, under the robot's published joint speed
    limits); the last two close the right and left hand (+1 closed, -1 open, in between part-open). The chest
    and head hold their pose (the head tilted at the table), as in the teleoperation the paper records.

    ## Observation (state)
    Proprioception (32): the 14 motor signals the paper records (12 arm joint angles, 2 gripper openings in
    m), the 12 arm joint speeds, the two fingertip centres (m, world); then the task's terms. Pixel modes
    render the head camera (``camera="head"``), the paper's first-person view; ``"top"`` is an orthographic
    plan view of the table and ``"front"`` a third-person view.

    ## Arguments
    ``cloth``: which cloths episodes draw from: ``"trained"`` (types A-C, the default), ``"untrained"``
    (D-F, held out), ``"all"``, or one type's letter; ``grasp``: ``"pinch"`` (the default: a closing hand
    attaches the nearest cloth vertex within 2.5 cm of its fingertips until it opens, like the pickers of cloth
    benchmarks) or ``"friction"`` (the round fingertips must hold the cloth by contact friction alone, on an
    elliptic friction cone; the scripted operator folds 15/20 trained cloths with it, see the README); plus
    :class:`StageEnv`'s.
    """

    proprio_dim = 32
    frame_skip = 50  # 2 ms physics, 10 Hz control (the paper records at 10 frames/s)
    max_depth = 3.0
    task_obs_dim = 0
    # a grasp edits the model while an episode runs (the pinch's vertex and anchor); on MuJoCo's batched
    # rollout these envs drifted from single envs by 1e-5 within an episode (the batched env's exactness test)
    own_physics = True

    def __init__(self, *, cloth: str = "trained", grasp: str = "pinch", **kwargs: Any) -> None:
        self.cloth_types = cloth_choices(cloth)
        if grasp not in GRASPS:
            raise ValueError(f"{self.task.env_id}: grasp={grasp!r} is not one of {GRASPS}.")
        self.cloth_name, self.grasp = cloth, grasp
        self.cloth = Cloth()
        super().__init__(**kwargs)
        m = self.model
        self.cloth.bind(m, self.data)
        self._arm_q = np.array([m.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._arm_d = np.array([m.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._arm_act = np.array([m.actuator(j).id for j in ARM_JOINTS])
        self._arm_range = m.jnt_range[[m.joint(j).id for j in ARM_JOINTS]].T.copy()
        self._grip_act = np.array([m.actuator(f"{s}_gripper").id for s in ARMS])
        self._finger_q = np.array([m.joint(f"{s}_finger_a").qposadr[0] for s in ARMS])
        self._tcp = np.array([m.site(f"{s}_tcp").id for s in ARMS])
        self._hand = np.array([m.body(f"{s}_hand").id for s in ARMS])
        self._pads = [{m.geom(f"{s}_pad_a").id, m.geom(f"{s}_pad_b").id} for s in ARMS]
        self._pinch = np.array([m.equality(f"{s}_pinch").id for s in ARMS])
        m.eq_data[self._pinch, 3:6] = 0.0  # the anchor on the vertex is its centre (set here, never per grasp)
        self._draw = np.zeros(DRAW_SIZE)
        self._attached = np.full(2, -1)  # pinch grasp: the vertex each hand holds (index into the cloth), or -1

    # ---------------------------------------------------------------- model
    def _family_kwargs(self) -> dict[str, Any]:
        return {"cloth": self.cloth_name, "grasp": self.grasp}

    def _build_model(self) -> mujoco.MjModel:
        spec = load_spec("nextage/cell.xml")
        for act in spec.actuators:  # joint servos take their joint's range as their control range
            if act.trntype == mujoco.mjtTrn.mjTRN_JOINT and not act.name.endswith("_gripper"):
                act.ctrlrange, act.ctrllimited = spec.joint(act.target).range, True
        add_cloth(spec)
        for body in spec.bodies:
            # the robot's controller holds its own weight (MuJoCo's gravity compensation), so the joint
            # servos track their targets; the cloth's vertices feel gravity
            if body.name not in ("world", "table") and not body.name.startswith("cloth"):
                body.gravcomp = 1.0
        if self.grasp == "pinch":
            # the attachment holds the cloth: fingertips that touched it too would push the corner away as they close
            for side in ARMS:
                for pad in ("a", "b"):
                    spec.geom(f"{side}_pad_{pad}").contype = 0
        else:
            # a single layer held between two round tips slips on the pyramidal cone whatever the squeeze: the
            # operator's folds went 0/12 -> 8/12 with Newton on an elliptic cone, impratio 50 (stiff, nearly
            # slip-free friction) and tips of friction 3 with torsional and rolling friction (condim 6)
            spec.option.cone, spec.option.solver = mujoco.mjtCone.mjCONE_ELLIPTIC, mujoco.mjtSolver.mjSOL_NEWTON
            spec.option.impratio = FRICTION_IMPRATIO
            for side in ARMS:
                for pad in ("a", "b"):
                    geom = spec.geom(f"{side}_pad_{pad}")
                    geom.condim, geom.friction = 6, [FRICTION_TIP, 0.02, 0.001]
        for side in ARMS:
            # the pinch grasp's attachment; its cloth vertex is chosen at run time (model.eq_obj2id)
            eq = spec.add_equality(name=f"{side}_pinch", type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_BODY)
            eq.name1, eq.name2, eq.active, eq.solref = f"{side}_hand", "cloth_0", False, [0.01, 1.0]
        return spec.compile()

    def _make_action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(14,), dtype=np.float32)

    def _state_dim(self) -> int:
        return self.proprio_dim + self.task_obs_dim

    # ---------------------------------------------------------------- episode
    def _reset_sim(self, rng: np.random.Generator) -> None:
        d, m = self.data, self.model
        self._draw = self.cloth.draw(rng, self.cloth_types)
        self.cloth.apply(self._draw)
        self._release_all()
        # the arms start near the init pose (operators never park them exactly), hands open
        q = HOME + rng.uniform(-0.03, 0.03, HOME.shape)
        d.qpos[self._arm_q] = q
        d.ctrl[self._arm_act] = q
        d.qpos[m.joint("HEAD_JOINT1").qposadr[0]] = HEAD_TILT
        d.ctrl[m.actuator("HEAD_JOINT1").id] = HEAD_TILT
        d.qpos[self._finger_q] = OPEN
        d.qpos[[m.joint(f"{s}_finger_b").qposadr[0] for s in ARMS]] = OPEN
        d.ctrl[self._grip_act] = OPEN
        self.cloth.lay_flat(self._draw)
        self._reset_task(rng)

    def _reset_task(self, rng: np.random.Generator) -> None:
        """Task-specific layout after the robot and the cloth are placed (none by default)."""
        del rng

    # ---------------------------------------------------------------- stepping
    def _apply_action(self, action: np.ndarray) -> None:
        d = self.data
        lo, hi = self._arm_range
        d.ctrl[self._arm_act] = np.clip(d.ctrl[self._arm_act] + action[:12] * MAX_DELTA, lo, hi)
        d.ctrl[self._grip_act] = OPEN * (1.0 - action[12:]) / 2.0
        if self.grasp == "pinch":
            self._update_pinch(action[12:] > 0.0)

    def _update_pinch(self, closing: np.ndarray) -> None:
        verts = self.cloth.vertices()
        for h in range(2):
            if closing[h] and self._attached[h] < 0:
                dist = np.linalg.norm(verts - self.data.site_xpos[self._tcp[h]], axis=1)
                k = int(np.argmin(dist))
                if dist[k] <= PINCH_REACH and k not in self._attached:
                    self._attach(h, k)
            elif not closing[h] and self._attached[h] >= 0:
                self._attached[h] = -1
                self.data.eq_active[self._pinch[h]] = 0

    def _attach(self, hand: int, vertex: int) -> None:
        """Hold ``vertex`` where it is, in the hand's frame (the connect's anchor on the hand)."""
        m, d = self.model, self.data
        e = self._pinch[hand]
        body = int(self.cloth.vert_bodies[vertex])
        m.eq_obj2id[e] = body
        rot = d.xmat[self._hand[hand]].reshape(3, 3)
        m.eq_data[e, 0:3] = rot.T @ (d.xpos[body] - d.xpos[self._hand[hand]])
        d.eq_active[e] = 1
        self._attached[hand] = vertex

    def _release_all(self) -> None:
        self._attached[:] = -1
        self.data.eq_active[self._pinch] = 0

    # ---------------------------------------------------------------- arm IK (experts, teleoperation)
    def arm_targets(self) -> np.ndarray:
        """The 12 arm joints' current position targets (what an action moves)."""
        return self.data.ctrl[self._arm_act].copy()

    def ik_targets(self, hand: int, pos: np.ndarray, yaw: float, targets: np.ndarray | None = None) -> np.ndarray:
        """Arm joint targets (12) that move hand ``hand``'s fingertip centre toward ``pos`` with the hand pointing
        down and its fingers closing along the horizontal direction ``yaw`` (rad): one damped least-squares
        step of differential IK from the current joint angles (the arm holds its own weight, so its servos
        track), the other arm's targets unchanged (``targets``, default :meth:`arm_targets`)."""
        m, d = self.model, self.data
        targets = self.arm_targets() if targets is None else np.array(targets, dtype=np.float64)
        cols = self._arm_d[6 * hand : 6 * hand + 6]
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, int(self._tcp[hand]))
        jac = np.vstack([jp[:, cols], jr[:, cols]])
        c, s = np.cos(yaw), np.sin(yaw)
        # the fingers point along the hand's -x: x up; the fingers close along the hand's y
        want = np.column_stack([[0.0, 0.0, 1.0], [c, s, 0.0], [s, -c, 0.0]])
        have = d.site_xmat[self._tcp[hand]].reshape(3, 3)
        rot_err = 0.5 * (np.cross(have[:, 0], want[:, 0]) + np.cross(have[:, 1], want[:, 1]) + np.cross(have[:, 2], want[:, 2]))
        err = np.concatenate([np.asarray(pos) - d.site_xpos[self._tcp[hand]], ROT_WEIGHT * rot_err])
        lam = 0.02
        jac[3:] *= ROT_WEIGHT
        dq = jac.T @ np.linalg.solve(jac @ jac.T + lam * lam * np.eye(6), err)
        # the null space leans toward the init pose, so the elbow stays where an operator keeps it
        q = d.qpos[self._arm_q[6 * hand : 6 * hand + 6]]
        null = np.eye(6) - np.linalg.pinv(jac) @ jac
        dq += 0.05 * null @ (HOME[6 * hand : 6 * hand + 6] - q)
        lo, hi = self._arm_range
        sl = slice(6 * hand, 6 * hand + 6)
        targets[sl] = np.clip(q + np.clip(dq, -MAX_DELTA, MAX_DELTA), lo[sl], hi[sl])
        return targets

    def home_tcp(self, hand: int) -> np.ndarray:
        """Where hand ``hand``'s fingertip centre is in the home pose (computed once per model)."""
        cache = self.__dict__.get("_home_tcp")
        if cache is None:
            data = mujoco.MjData(self.model)
            data.qpos[self._arm_q] = HOME
            mujoco.mj_kinematics(self.model, data)
            cache = self._home_tcp = data.site_xpos[self._tcp].copy()
        return cache[hand].copy()

    def action_for(self, targets: np.ndarray, grip: np.ndarray) -> np.ndarray:
        """The action that moves the arm targets to ``targets`` (clipped to one step) with hand commands ``grip``."""
        delta = (np.asarray(targets) - self.arm_targets()) / MAX_DELTA
        return np.concatenate([np.clip(delta, -1.0, 1.0), np.clip(grip, -1.0, 1.0)]).astype(np.float32)

    # ---------------------------------------------------------------- readings
    def motor_signals(self) -> np.ndarray:
        """The 14 signals the paper records: 12 arm joint angles (rad) and the 2 hands' openings (m)."""
        return np.concatenate([self.data.qpos[self._arm_q], self.data.qpos[self._finger_q]])

    def tcp(self, hand: int) -> np.ndarray:
        """Centre of hand ``hand``'s fingertips (0 right, 1 left), world frame."""
        return self.data.site_xpos[self._tcp[hand]].copy()

    def held_vertices(self, hand: int) -> np.ndarray:
        """Cloth vertices hand ``hand`` holds: attached (pinch), or touched by both fingertips (friction)."""
        if self.grasp == "pinch":
            k = int(self._attached[hand])
            return np.array([k] if k >= 0 else [], dtype=int)
        d, cloth = self.data, self.cloth
        con = d.contact
        geom, flex, vert, elem = con.geom, con.flex, con.vert, con.elem  # (ncon, 2) arrays
        touched: list[set[int]] = [set(), set()]
        for k, pad in enumerate(sorted(self._pads[hand])):
            for side in (0, 1):
                rows = np.flatnonzero((geom[:, side] == pad) & (flex[:, 1 - side] == cloth.flex))
                for r in rows:
                    # a flex contact names a vertex, or an element (a triangle): then its three vertices
                    v = int(vert[r, 1 - side])
                    touched[k].update([v] if v >= 0 else cloth.element(int(elem[r, 1 - side])))
        # both tips on the cloth (on one vertex, or each on its side of a thin fold): it is held between them
        both = touched[0] | touched[1] if touched[0] and touched[1] else set()
        return np.array(sorted(both), dtype=int)

    def holding(self, hand: int, lift: float = 0.02) -> bool:
        """Whether hand ``hand`` holds the cloth off the table: a held vertex at least ``lift`` above the sheet."""
        held = self.held_vertices(hand)
        return bool(len(held)) and bool(self.cloth.vertices()[held, 2].max() >= SHEET_Z + lift)

    def _state_obs(self) -> np.ndarray:
        d = self.data
        proprio = np.concatenate([self.motor_signals(), d.qvel[self._arm_d], d.site_xpos[self._tcp].ravel()])
        return np.concatenate([proprio, self._task_obs()]).astype(np.float32)

    def _task_obs(self) -> np.ndarray:
        return np.zeros(0)

    # ---------------------------------------------------------------- state
    def _extra_state(self) -> np.ndarray:
        anchors = self.model.eq_data[self._pinch, 0:3].ravel()
        return np.concatenate([self._draw, self._attached.astype(np.float64), anchors])

    def _set_extra_state(self, extra: np.ndarray) -> None:
        self._draw = np.array(extra[:DRAW_SIZE])
        self.cloth.apply(self._draw)
        self._attached = np.round(extra[DRAW_SIZE : DRAW_SIZE + 2]).astype(int)
        anchors = np.asarray(extra[DRAW_SIZE + 2 : DRAW_SIZE + 8]).reshape(2, 3)
        for h in range(2):
            e = self._pinch[h]
            self.model.eq_data[e, 0:3] = anchors[h]
            if self._attached[h] >= 0:
                self.model.eq_obj2id[e] = int(self.cloth.vert_bodies[self._attached[h]])
        mujoco.mj_forward(self.model, self.data)
