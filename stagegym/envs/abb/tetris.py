"""Tetris: move a wooden T-tetromino onto its outline on the desk (BODA paper, task "Tes.")."""

from __future__ import annotations

import mujoco
import numpy as np

from stagegym.envs.abb import sensor_kernels as K
from stagegym.envs.abb.base import (
    PAD_SLOTS,
    PROP_CONAFFINITY,
    PROP_CONTYPE,
    SensorStageEnv,
    add_contact_sensor,
    desk_task,
    add_target_marker,
    quat_yaw,
    wrap_angle,
    yaw_quat,
)
from stagegym.envs.abb.expert import CLOSED, OPEN, Phase, ScriptedExpert
from stagegym.envs.abb.robot import FINGER_PADS
from stagegym.spec import Stage

CELL = 0.025  # edge of one tetromino cell (m)
HALF = CELL / 2
#: cell centres of the T in the block frame: a bar of three along x and a stem towards +y
T_CELLS = ((-CELL, 0.0), (0.0, 0.0), (CELL, 0.0), (0.0, CELL))
STEM = np.array([0.0, CELL + 0.003, 0.0])  # where the jaws take the block (near the stem tip), closing along x
_STEM = tuple(STEM.tolist())
GRASP_Z = HALF + 0.006  # tool height above the desk when the jaws hold the stem
LIFT = 0.04  # "picked up": block raised at least this much
POS_TOL, YAW_TOL = 0.015, 0.12  # put down in place: within 1.5 cm and about 7 degrees
MOVE_TOL = 0.02


class TetrisEnv(SensorStageEnv):
    """Tetris with the ABB YuMi arm: catch the T-block, pick it up, move it over its outline, put it down.

    ## Action
    See :class:`~stagegym.envs.abb.base.AbbDeskEnv` (``ee``: 5-D tool deltas + grip).

    ## Observation (state)
    25 arm terms, then block position (3), block orientation quaternion (4), block linear velocity (3),
    target position (3), target yaw as sin/cos (2): 40 in all.

    ## Reward
    ``sparse``: +1 per stage completed. ``dense``: potential-based shaping on stage progress
    (tool-to-stem distance, lift height, block-to-outline distance, placement error).

    ## Stages
    | # | name | done when |
    |---|------|-----------|
    | 0 | catch | both jaws touch the block |
    | 1 | pick_up | still held by both jaws, block raised >= 4 cm |
    | 2 | move | still held and raised >= 2 cm, over the outline within 2 cm and 0.12 rad |
    | 3 | put_down | released (no jaw contact), flat on the desk and at rest, within 1.5 cm and 0.12 rad of the outline, and it touched the desk while still held (set down, not dropped) |

    The block starts on one side of the robot (random pose), the outline on the other (random pose).

    ## Version history
    * v0: first release.
    """

    task = desk_task(
        "Tetris",
        (
            Stage("catch", "both gripper jaws in contact with the T-block"),
            Stage("pick_up", "block held by both jaws and raised at least 4 cm above the desk"),
            Stage("move", "block held, raised >= 2 cm, over its outline within 2 cm and 0.12 rad"),
            Stage("put_down", "block released, flat and at rest on the desk, within 1.5 cm / 0.12 rad of the outline, set down while held"),
        ),
        max_episode_steps=200,
    )
    task_obs_dim = 15
    sensor_kind = K.TETRIS

    # ---------------------------------------------------------------- model
    def _add_props(self, spec: mujoco.MjSpec) -> None:
        block = spec.worldbody.add_body(name="tetromino", pos=[0.4, -0.1, HALF])
        block.add_freejoint(name="tetromino_free")
        for i, (x, y) in enumerate(T_CELLS):
            block.add_geom(
                name=f"tetromino_cell_{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[x, y, 0.0],
                size=[HALF, HALF, HALF],
                density=600.0,
                rgba=[0.85, 0.45, 0.15, 1.0],
                friction=[0.6, 0.005, 0.0001],
                contype=PROP_CONTYPE,
                conaffinity=PROP_CONAFFINITY,
            )
        # the grasp and touch checks read these (sensor_kernels.sensor_predicate), not the contact list (see add_contact_sensor)
        add_contact_sensor(spec, "tetromino_left_pad", FINGER_PADS[0], "tetromino", normals=True)
        add_contact_sensor(spec, "tetromino_right_pad", FINGER_PADS[1], "tetromino", normals=True)
        add_contact_sensor(spec, "tetromino_desk", "desk_top", "tetromino", normals=False)
        add_target_marker(
            spec,
            "tetromino_target",
            [((x, y, 0.0006), (HALF - 0.001, HALF - 0.001, 0.0005)) for x, y in T_CELLS],
            rgba=(0.15, 0.7, 0.3, 0.55),
        )

    def _bind_task(self) -> None:
        m = self.model
        self._block = m.body("tetromino").id
        self._block_geoms = self._body_geoms("tetromino")
        self._block_qadr = m.joint("tetromino_free").qposadr[0]
        self._block_dadr = m.joint("tetromino_free").dofadr[0]
        self._target_mocap = m.body("tetromino_target").mocapid[0]
        ids = np.zeros(8, dtype=np.int64)
        ids[K.T_BLOCK], ids[K.T_BLOCK_DOF], ids[K.T_TARGET], ids[K.T_TCP] = self._block, self._block_dadr, self._target_mocap, self.arm.h.tcp
        ids[K.T_LEFT], ids[K.T_RIGHT], ids[K.T_DESK] = (m.sensor(n).adr[0] for n in ("tetromino_left_pad", "tetromino_right_pad", "tetromino_desk"))
        ids[K.T_SLOTS] = PAD_SLOTS
        consts = {"LIFT": LIFT, "MOVE_TOL": MOVE_TOL, "POS_TOL": POS_TOL, "YAW_TOL": YAW_TOL, "HALF": HALF}
        consts = np.array([*(consts[c] for c in K.T_CONSTS), *STEM])
        self._bind_sensor_stages(ids, consts, {id(self._block_geoms): (ids[K.T_LEFT], ids[K.T_RIGHT])})

    def _reset_task(self, rng: np.random.Generator) -> None:
        side = rng.choice([-1.0, 1.0])
        block_xy = np.array([rng.uniform(0.3, 0.44), side * rng.uniform(0.06, 0.15)])
        target_xy = np.array([rng.uniform(0.3, 0.44), -side * rng.uniform(0.06, 0.15)])
        q = self._block_qadr
        self.data.qpos[q : q + 3] = [*block_xy, HALF]
        self.data.qpos[q + 3 : q + 7] = yaw_quat(rng.uniform(-0.7, 0.7))
        self.data.mocap_pos[self._target_mocap] = [*target_xy, 0.0]
        self.data.mocap_quat[self._target_mocap] = yaw_quat(rng.uniform(-0.7, 0.7))
        self._placed = False

    # ---------------------------------------------------------------- readings
    def block_pos(self) -> np.ndarray:
        return self.data.xpos[self._block].copy()

    def block_yaw(self) -> float:
        return quat_yaw(self.data.xquat[self._block])

    def target_pos(self) -> np.ndarray:
        return self.data.mocap_pos[self._target_mocap].copy()

    def target_yaw(self) -> float:
        return quat_yaw(self.data.mocap_quat[self._target_mocap])

    def stem_pos(self) -> np.ndarray:
        """World position of the stem cell's centre (where the jaws take the block)."""
        return np.array(self._point_on(self._block, _STEM))

    class Expert(ScriptedExpert):
        """Scripted Tetris expert.

        Mistakes:
            ``slip``: the right motions, but the jaws close only part way, so nothing is caught
            (stage ``catch`` fails; the rest of the script runs on without the block).
            ``drop``: a correct catch, lift and move, then the block is let go 6 cm above the
            outline instead of being set down (the outcome, the block on the outline, may be
            reached, but by the wrong action: stage ``put_down`` fails).
        """

        MISTAKES = {"slip": "jaws do not close on the block", "drop": "block dropped onto the outline from 6 cm"}
        MISTAKE_STAGE = {"slip": 0, "drop": 3}

        def build_phases(self) -> list[Phase]:
            env: TetrisEnv = self.env
            grip_closed = -0.4 if self.mistake == "slip" else CLOSED  # -0.4: jaws stop at 35 mm, the stem is 25 mm
            carry_z = 0.1
            place_z = GRASP_Z - 0.006 if self.mistake != "drop" else GRASP_Z + 0.06
            state: dict = {"grasp_yaw": 0.0, "grasp_xy": np.zeros(2)}

            def grasp_yaw() -> float:
                # The jaws are symmetric: take the block yaw modulo pi closest to zero.
                return wrap_angle(env.block_yaw(), np.pi)

            def over_stem(z: float):
                def target():
                    p = env.stem_pos()
                    p[2] = z
                    return p, grasp_yaw(), OPEN

                return target

            def aligned() -> bool:
                if abs(wrap_angle(env.arm.tcp_yaw() - grasp_yaw(), np.pi)) > 0.03:
                    return False
                state["grasp_yaw"] = grasp_yaw()
                state["grasp_xy"] = env.stem_pos()[:2]
                return True

            def descend():
                return np.array([*state["grasp_xy"], GRASP_Z]), state["grasp_yaw"], OPEN

            def hold(z: float, grip: float):
                def target():
                    p = env.stem_pos()
                    p[2] = z
                    return p, state["grasp_yaw"], grip

                return target

            def over_target(z: float, grip: float):
                def target():
                    # Where the stem must be when the block sits on its outline, offset by how
                    # the block currently sits in the hand.
                    ty = env.target_yaw()
                    rot = np.array([[np.cos(ty), -np.sin(ty)], [np.sin(ty), np.cos(ty)]])
                    stem_goal = env.target_pos()[:2] + rot @ STEM[:2]
                    hand_off = env.arm.tcp_pos()[:2] - env.stem_pos()[:2]
                    p = np.array([*(stem_goal + hand_off), z])
                    yaw_off = wrap_angle(env.arm.tcp_yaw() - env.block_yaw(), np.pi)
                    return p, wrap_angle(ty + yaw_off, np.pi), grip

                return target

            def touched_down() -> bool:
                return self.mistake == "drop" or env._on_desk(env._block_geoms)

            def release():
                p = env.arm.tcp_pos()
                return p, env.arm.target_yaw, OPEN

            def retreat():
                p = env.arm.tcp_pos()
                p[2] = 0.15
                return p, env.arm.target_yaw, OPEN

            return [
                Phase("approach", over_stem(0.06), tol=0.004, max_steps=60, until=aligned),
                Phase("descend", descend, tol=0.004, max_steps=40, speed=0.7),
                Phase("close", hold(GRASP_Z, grip_closed), tol=None, min_steps=6),
                Phase("lift", hold(carry_z, grip_closed), tol=0.01, max_steps=40),
                Phase("carry", over_target(carry_z, grip_closed), tol=0.006, min_steps=4, max_steps=80),
                Phase("lower", over_target(place_z, grip_closed), tol=None if self.mistake != "drop" else 0.004, max_steps=40, speed=0.5, until=touched_down),
                Phase("release", release, tol=None, min_steps=6),
                Phase("retreat", retreat, tol=0.01, max_steps=30),
            ]
