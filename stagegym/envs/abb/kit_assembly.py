"""Kit Assembly: drag a kit tray into place, then put a nut into it (BODA paper, task "K.A.")."""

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

# Tray: floor 12 x 10 cm, 2 cm walls, a 2.4 cm tab standing on the wall nearest the robot.
TRAY_HALF = np.array([0.06, 0.05])
FLOOR_H = 0.006
WALL_T, WALL_H = 0.006, 0.02
HANDLE = np.array([-0.06, 0.0, FLOOR_H + WALL_H + 0.012])  # centre of the tab, tray frame
HANDLE_HALF = (0.004, 0.012, 0.012)
SLOT = np.array([0.02, 0.0])  # where the nut goes, tray frame (marked on the floor)
NUT_R, NUT_HALF_H = 0.012, 0.008
HANDLE_GRASP_Z = HANDLE[2] + 0.002  # tool height when holding the tab
NUT_GRASP_Z = NUT_HALF_H + 0.008  # jaw tips 2 mm above the nut's bottom
POS_TOL, YAW_TOL = 0.02, 0.15
SLOT_TOL = 0.025
_SLOT3 = np.array([SLOT[0], SLOT[1], 0.0])


class KitAssemblyEnv(SensorStageEnv):
    """Kit Assembly with the ABB YuMi arm: grasp the kit tray, drag it to its target, move to the nut, pick the nut up, place it in the kit.

    ## Action
    See :class:`~stagegym.envs.abb.base.AbbDeskEnv` (``ee``: 5-D tool deltas + grip).

    ## Observation (state)
    25 arm terms, then tray position (3) and quaternion (4), nut position (3) and quaternion (4),
    tray target position (3) and yaw as sin/cos (2): 44 in all.

    ## Reward
    ``sparse``: +1 per stage completed. ``dense``: potential-based shaping on stage progress.

    ## Stages
    | # | name | done when |
    |---|------|-----------|
    | 0 | grasp_kit | both jaws pinch the tray (its tab, or the tab and the wall below it) |
    | 1 | drag_kit | still pinching, tray on the desk within 2 cm / 0.15 rad of its target outline |
    | 2 | move_to_nut | tray released and still in place; tool above the nut (within 1.5 cm in xy, 1-8 cm above it) |
    | 3 | pick_nut | both jaws pinch the nut, raised at least 3 cm |
    | 4 | place_nut | nut released, upright and at rest on the tray floor within 2.5 cm of the slot mark, set down while held (not dropped); tray still in place |

    ## Version history
    * v0: first release.
    """

    task = desk_task(
        "KitAssembly",
        (
            Stage("grasp_kit", "both jaws pinch the kit tray (its tab or the wall below it)"),
            Stage("drag_kit", "tray pinched and on the desk, within 2 cm / 0.15 rad of its target outline"),
            Stage("move_to_nut", "tray released in place; tool 1-8 cm above the nut, within 1.5 cm in xy"),
            Stage("pick_nut", "nut pinched by both jaws and raised at least 3 cm"),
            Stage("place_nut", "nut released, upright, at rest on the tray floor within 2.5 cm of the slot, set down while held"),
        ),
        max_episode_steps=300,
    )
    task_obs_dim = 19
    sensor_kind = K.KIT

    # ---------------------------------------------------------------- model
    def _add_props(self, spec: mujoco.MjSpec) -> None:
        box = mujoco.mjtGeom.mjGEOM_BOX
        tray = spec.worldbody.add_body(name="kit", pos=[0.4, -0.15, 0.0])
        tray.add_freejoint(name="kit_free")
        hx, hy = TRAY_HALF
        colour = [0.2, 0.35, 0.75, 1.0]
        walls = {
            "floor": ([0.0, 0.0, FLOOR_H / 2], [hx, hy, FLOOR_H / 2]),
            "wall_near": ([-hx + WALL_T / 2, 0.0, FLOOR_H + WALL_H / 2], [WALL_T / 2, hy, WALL_H / 2]),
            "wall_far": ([hx - WALL_T / 2, 0.0, FLOOR_H + WALL_H / 2], [WALL_T / 2, hy, WALL_H / 2]),
            "wall_left": ([0.0, hy - WALL_T / 2, FLOOR_H + WALL_H / 2], [hx - WALL_T, WALL_T / 2, WALL_H / 2]),
            "wall_right": ([0.0, -hy + WALL_T / 2, FLOOR_H + WALL_H / 2], [hx - WALL_T, WALL_T / 2, WALL_H / 2]),
            "handle": (list(HANDLE), list(HANDLE_HALF)),
        }
        for part, (pos, size) in walls.items():
            tray.add_geom(
                name=f"kit_{part}",
                type=box,
                pos=pos,
                size=size,
                density=1200.0,
                rgba=colour if part != "handle" else [0.15, 0.15, 0.2, 1.0],
                friction=[0.4, 0.005, 0.0001],
                contype=PROP_CONTYPE,
                conaffinity=PROP_CONAFFINITY,
            )
        tray.add_geom(
            name="kit_slot_mark",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[SLOT[0], SLOT[1], FLOOR_H + 0.0003],
            size=[NUT_R + 0.004, 0.0003, 0.0],
            rgba=[0.95, 0.9, 0.3, 1.0],
            contype=0,
            conaffinity=0,
            group=2,
        )
        nut = spec.worldbody.add_body(name="nut", pos=[0.35, 0.12, NUT_HALF_H])
        nut.add_freejoint(name="nut_free")
        nut.add_geom(
            name="nut_geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[NUT_R, NUT_HALF_H, 0.0],
            density=7800.0 * 0.45,  # a hex nut with its hole: about 45 % of the solid
            rgba=[0.8, 0.65, 0.3, 1.0],
            friction=[0.6, 0.005, 0.0001],
            contype=PROP_CONTYPE,
            conaffinity=PROP_CONAFFINITY,
        )
        # the grasp and touch checks read these (sensor_kernels.sensor_predicate), not the contact list (see add_contact_sensor)
        for body in ("kit", "nut"):
            add_contact_sensor(spec, f"{body}_left_pad", FINGER_PADS[0], body, normals=True)
            add_contact_sensor(spec, f"{body}_right_pad", FINGER_PADS[1], body, normals=True)
        add_contact_sensor(spec, "nut_kit_floor", "kit_floor", "nut", normals=False)
        t = 0.002
        add_target_marker(
            spec,
            "kit_target",
            [
                ((0.0, hy, 0.0006), (hx, t, 0.0005)),
                ((0.0, -hy, 0.0006), (hx, t, 0.0005)),
                ((hx, 0.0, 0.0006), (t, hy, 0.0005)),
                ((-hx, 0.0, 0.0006), (t, hy, 0.0005)),
            ],
            rgba=(0.15, 0.7, 0.3, 0.7),
        )

    def _bind_task(self) -> None:
        m = self.model
        self._tray = m.body("kit").id
        self._tray_geoms = self._body_geoms("kit")
        self._floor_geom = np.array([m.geom("kit_floor").id])
        self._nut = m.body("nut").id
        self._nut_geoms = self._body_geoms("nut")
        self._tray_qadr = m.joint("kit_free").qposadr[0]
        self._nut_qadr = m.joint("nut_free").qposadr[0]
        self._nut_dadr = m.joint("nut_free").dofadr[0]
        self._target_mocap = m.body("kit_target").mocapid[0]
        ids = np.zeros(11, dtype=np.int64)
        ids[K.K_TRAY], ids[K.K_NUT], ids[K.K_NUT_DOF] = self._tray, self._nut, self._nut_dadr
        ids[K.K_TARGET], ids[K.K_TCP], ids[K.K_SLOTS] = self._target_mocap, self.arm.h.tcp, PAD_SLOTS
        sensors = ("kit_left_pad", "kit_right_pad", "nut_left_pad", "nut_right_pad", "nut_kit_floor")
        ids[K.K_LEFT_TRAY : K.K_FLOOR_NUT + 1] = [m.sensor(n).adr[0] for n in sensors]
        consts = {"POS_TOL": POS_TOL, "YAW_TOL": YAW_TOL, "SLOT_TOL": SLOT_TOL, "FLOOR_H": FLOOR_H, "NUT_HALF_H": NUT_HALF_H}
        consts = np.array([*(consts[c] for c in K.K_CONSTS), *HANDLE, *_SLOT3])
        pinches = {
            id(self._tray_geoms): (ids[K.K_LEFT_TRAY], ids[K.K_RIGHT_TRAY]),
            id(self._nut_geoms): (ids[K.K_LEFT_NUT], ids[K.K_RIGHT_NUT]),
        }
        self._bind_sensor_stages(ids, consts, pinches)

    def _reset_task(self, rng: np.random.Generator) -> None:
        side = rng.choice([-1.0, 1.0])
        tray_xy = np.array([rng.uniform(0.36, 0.42), side * rng.uniform(0.13, 0.16)])
        target_xy = np.array([rng.uniform(0.36, 0.42), side * rng.uniform(0.02, 0.05)])
        nut_xy = np.array([rng.uniform(0.3, 0.38), -side * rng.uniform(0.11, 0.16)])
        q = self._tray_qadr
        self.data.qpos[q : q + 3] = [*tray_xy, 0.0]
        self.data.qpos[q + 3 : q + 7] = yaw_quat(rng.uniform(-0.25, 0.25))
        q = self._nut_qadr
        self.data.qpos[q : q + 3] = [*nut_xy, NUT_HALF_H]
        self.data.qpos[q + 3 : q + 7] = yaw_quat(rng.uniform(-np.pi, np.pi))
        self.data.mocap_pos[self._target_mocap] = [*target_xy, 0.0]
        self.data.mocap_quat[self._target_mocap] = yaw_quat(rng.uniform(-0.25, 0.25))
        self._placed = False

    # ---------------------------------------------------------------- readings
    def tray_pos(self) -> np.ndarray:
        return self.data.xpos[self._tray].copy()

    def tray_yaw(self) -> float:
        return quat_yaw(self.data.xquat[self._tray])

    def nut_pos(self) -> np.ndarray:
        return self.data.xpos[self._nut].copy()

    def target_pos(self) -> np.ndarray:
        return self.data.mocap_pos[self._target_mocap].copy()

    def target_yaw(self) -> float:
        return quat_yaw(self.data.mocap_quat[self._target_mocap])

    def tray_point(self, local: np.ndarray) -> np.ndarray:
        """World position of a point given in the tray frame."""
        return np.array(self._point_on(self._tray, tuple(np.asarray(local, dtype=np.float64).tolist())))

    class Expert(ScriptedExpert):
        """Scripted Kit Assembly expert.

        Mistakes:
            ``let_go``: the tab is grasped, then the jaws open and the arm makes the whole drag
            motion without the tray (the right motion, not the outcome: ``drag_kit`` fails).
            ``drop``: everything right until the nut is let go 6 cm above the slot instead of being
            set down (``place_nut`` fails even when the nut lands in the kit).
        """

        MISTAKES = {"let_go": "drag motion made with an empty hand", "drop": "nut dropped into the kit from 6 cm"}
        MISTAKE_STAGE = {"let_go": 1, "drop": 4}

        def build_phases(self) -> list[Phase]:
            env: KitAssemblyEnv = self.env
            drag_grip = OPEN if self.mistake == "let_go" else CLOSED
            carry_z = 0.1
            place_z = FLOOR_H + NUT_GRASP_Z - 0.005 if self.mistake != "drop" else FLOOR_H + NUT_GRASP_Z + 0.06
            state: dict = {"xy": np.zeros(2), "yaw": 0.0}

            def handle_yaw() -> float:
                return wrap_angle(env.tray_yaw(), np.pi)

            def over_handle(z: float):
                def target():
                    p = env.tray_point(HANDLE)
                    p[2] = z
                    return p, handle_yaw(), OPEN

                return target

            def freeze(point, yaw_goal):
                """End a phase once the tool yaw matches, remembering where to go straight down."""

                def until() -> bool:
                    if abs(wrap_angle(env.arm.tcp_yaw() - yaw_goal(), np.pi)) > 0.03:
                        return False
                    state["xy"] = point()[:2]
                    state["yaw"] = yaw_goal()
                    return True

                return until

            def frozen(z: float, grip: float):
                def target():
                    return np.array([*state["xy"], z]), state["yaw"], grip

                return target

            def drag():
                # The tab must end where it sits when the tray is on its target outline.
                ty = env.target_yaw()
                c, s = np.cos(ty), np.sin(ty)
                goal = env.target_pos()[:2] + np.array([[c, -s], [s, c]]) @ HANDLE[:2]
                return np.array([*goal, HANDLE_GRASP_Z]), wrap_angle(ty, np.pi), drag_grip

            def hold_here(grip: float):
                def target():
                    return env.arm.target_pos.copy(), env.arm.target_yaw, grip

                return target

            def up(z: float, grip: float):
                def target():
                    p = env.arm.target_pos.copy()
                    p[2] = z
                    return p, env.arm.target_yaw, grip

                return target

            def over_nut(z: float):
                def target():
                    p = env.nut_pos()
                    p[2] = z
                    return p, 0.0, OPEN

                return target

            def over_slot(z: float):
                def target():
                    slot = env.tray_point(np.array([SLOT[0], SLOT[1], 0.0]))
                    hand_off = env.arm.tcp_pos()[:2] - env.nut_pos()[:2]
                    return np.array([*(slot[:2] + hand_off), z]), 0.0, CLOSED

                return target

            def nut_down() -> bool:
                return self.mistake == "drop" or env._touching(env._floor_geom, env._nut_geoms)

            return [
                Phase("approach_kit", over_handle(0.09), tol=0.005, max_steps=60, until=freeze(lambda: env.tray_point(HANDLE), handle_yaw)),
                Phase("descend_kit", frozen(HANDLE_GRASP_Z, OPEN), tol=0.004, max_steps=40, speed=0.7),
                Phase("close_kit", frozen(HANDLE_GRASP_Z, CLOSED), tol=None, min_steps=6),
                Phase("let_go" if self.mistake == "let_go" else "hold", hold_here(drag_grip), tol=None, min_steps=4 if self.mistake == "let_go" else 0),
                Phase("drag", drag, tol=0.004, min_steps=3, max_steps=80, speed=0.4),
                Phase("release_kit", hold_here(OPEN), tol=None, min_steps=8),
                Phase("lift_off", up(carry_z, OPEN), tol=0.01, max_steps=40, speed=0.4),
                Phase("to_nut", over_nut(carry_z), tol=0.01, max_steps=60),  # high, clear of the tray's tab
                Phase("above_nut", over_nut(0.05), tol=0.004, min_steps=2, max_steps=30),
                Phase("descend_nut", over_nut(NUT_GRASP_Z), tol=0.004, max_steps=40, speed=0.6),
                Phase("close_nut", hold_here(CLOSED), tol=None, min_steps=6),
                Phase("lift_nut", up(carry_z, CLOSED), tol=0.01, max_steps=40),
                Phase("to_slot", over_slot(carry_z), tol=0.005, min_steps=3, max_steps=80),
                Phase("lower_nut", over_slot(place_z), tol=None if self.mistake != "drop" else 0.004, max_steps=40, speed=0.5, until=nut_down),
                Phase("release_nut", hold_here(OPEN), tol=None, min_steps=6),
                Phase("retreat", up(0.15, OPEN), tol=0.01, max_steps=30),
            ]
