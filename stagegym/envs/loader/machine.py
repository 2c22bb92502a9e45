"""LoaderEnv: a compact articulated wheel-loader (Avant 635 class) at a granular pile, in three seasons."""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from stagegym.envs.base import StageEnv
from stagegym.envs.loader.seasons import LOOK_SIZE, SEASONS, add_looks, apply_look, draw_look
from stagegym.envs.loader.seasons import season as season_named
from stagegym.envs.loader.soil import BucketShape, Soil, SoilGrid
from stagegym.sim.assets import load_spec

#: the stereo camera's left image (the paper's egocentric view), its right image, a fixed site view
CAMERAS: tuple[str, ...] = ("cabin_left", "cabin_right", "site_cam")
WHEELS: tuple[str, ...] = ("wheel_rl", "wheel_rr", "wheel_fl", "wheel_fr")
HYDRAULICS: tuple[str, ...] = ("steer", "boom", "bucket", "telescope")
WHEEL_R = 0.29
MAX_SPEED = 1.5  #: m/s at full throttle (the machine's top speed is 3.3 m/s; field work runs slower)
#: valve-limited joint speeds at full command: steering 33 deg/s (ROBOTS.md), boom, bucket, telescope
RATES = np.array([0.58, 0.4, 0.8, 0.3])
SOIL_EVERY = 5  #: physics steps between soil updates (50 ms)


class LoaderEnv(StageEnv):
    """The wheel-loader family: an articulated, frame-steered loader with a boom and a bucket at a pile.

    ## Action
    Box(-1, 1, (4,)): ``[throttle, steering, boom, bucket]``. Throttle sets the speed of all four wheels
    (hydrostatic drive, +1 = 1.5 m/s forward, -1 reverse); steering, boom and bucket open the valves of their
    cylinders (+1 = full speed: steering 33 deg/s to the left, boom up 0.4 rad/s, bucket curl back 0.8 rad/s).
    With ``telescopic=True`` a fifth entry extends (+) or retracts the telescopic boom; by default the
    telescope is locked retracted, as in the field experiments.

    ## Observation (state)
    Proprioception (22): steering, boom, bucket and telescope positions (4) and speeds (4), wheel speeds (4),
    hydraulic loads (the four cylinders' forces, kN) (4), wheel odometry (distance driven, m) (1), front-frame
    pose ``x, y, sin(yaw), cos(yaw)`` (4), forward speed (1); then the task's terms.
    Pixel modes render the cabin stereo camera's left image (``camera="cabin_left"``); depth is metres, up
    to 12 m.

    ## Arguments
    ``season``: ``"summer"``, ``"autumn"`` or ``"winter"`` (looks and material; see
    :mod:`stagegym.envs.loader.seasons`); ``telescopic``: unlock the telescopic boom; plus :class:`StageEnv`'s.
    """

    proprio_dim = 22
    frame_skip = 10  # 10 ms physics, 10 Hz control
    max_depth = 12.0
    task_obs_dim = 0

    def __init__(self, *, season: str = "summer", telescopic: bool = False, **kwargs: Any) -> None:
        if season not in SEASONS:
            raise ValueError(f"{self.task.env_id}: season={season!r} is not one of {SEASONS}.")
        self.season_name = season
        self.season = season_named(season)
        self.telescopic = bool(telescopic)
        self.soil = Soil(SoilGrid(), BucketShape(), self.season.material)
        super().__init__(**kwargs)
        m = self.model
        self.soil.bind(m, self.data)
        self._wheel_q = np.array([m.joint(w).qposadr[0] for w in WHEELS])
        self._wheel_d = np.array([m.joint(w).dofadr[0] for w in WHEELS])
        self._hyd_q = np.array([m.joint(j).qposadr[0] for j in HYDRAULICS])
        self._hyd_d = np.array([m.joint(j).dofadr[0] for j in HYDRAULICS])
        self._drive = np.array([m.actuator(f"drive_{w.split('_')[1]}").id for w in WHEELS])
        self._valves = np.array([m.actuator(j).id for j in HYDRAULICS])
        self._valve_act = np.array([m.actuator_actadr[a] for a in self._valves])
        self._front = m.body("front_frame").id
        self._root_q = m.joint("root").qposadr[0]
        self._lip = m.site("bucket_lip").id
        self._bucket = m.body("bucket").id
        self._look = np.zeros(LOOK_SIZE)

    # ---------------------------------------------------------------- model
    def _family_kwargs(self) -> dict[str, Any]:
        return {"season": self.season_name, "telescopic": self.telescopic}

    def _build_model(self) -> mujoco.MjModel:
        spec = load_spec("loader/site.xml")
        add_looks(spec, self.season)
        spec.worldbody.add_geom(
            name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[40, 40, 0.1], material="ground",
            contype=1, conaffinity=2, friction=[self.season.ground_friction, 0.01, 0.001],
        )
        self.soil.add_to_spec(spec, material="dug")
        spec.geom("pile").material = "heap"
        return spec.compile()

    def _make_action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(5 if self.telescopic else 4,), dtype=np.float32)

    def _state_dim(self) -> int:
        return self.proprio_dim + self.task_obs_dim

    # ---------------------------------------------------------------- episode
    def _place_machine(self, x: float, y: float, yaw: float, steer: float = 0.0, boom: float = 0.0, bucket: float = 0.0) -> None:
        """Put the machine at rest with its articulation joint at ``(x, y)`` facing ``yaw``."""
        d = self.data
        q = self._root_q
        d.qpos[q : q + 3] = [x, y, WHEEL_R]
        d.qpos[q + 3 : q + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        d.qpos[self._hyd_q] = [steer, boom, bucket, 0.0]
        d.act[self._valve_act] = [steer, boom, bucket, 0.0]

    def _reset_sim(self, rng: np.random.Generator) -> None:
        self._look = draw_look(rng)
        apply_look(self.model, self._look, self.season)
        self._reset_task(rng)

    @abstractmethod
    def _reset_task(self, rng: np.random.Generator) -> None:
        """Lay out the task (the pile, the machine's start) after the season's look is drawn."""

    # ---------------------------------------------------------------- stepping
    def _apply_action(self, action: np.ndarray) -> None:
        d = self.data
        d.ctrl[self._drive] = action[0] * MAX_SPEED / WHEEL_R
        valves = np.zeros(4)
        valves[:3] = action[1:4]
        if self.telescopic:
            valves[3] = action[4]
        d.ctrl[self._valves] = valves * RATES

    def _simulate(self) -> None:
        """``frame_skip`` physics steps with a soil update every :data:`SOIL_EVERY` (see StageEnv._simulate:
        the data ends at the position stage of the new state)."""
        m, d = self.model, self.data
        self._tick += 1
        mujoco.mj_step2(m, d)
        for k in range(1, self.frame_skip):
            if k % SOIL_EVERY == 0:
                self.soil.update()
            mujoco.mj_step(m, d)
        self.soil.update()
        mujoco.mj_step1(m, d)

    # ---------------------------------------------------------------- readings
    def front_pose(self) -> tuple[np.ndarray, float]:
        """Position and heading of the front frame (the frame the bucket and cabin ride on)."""
        xmat = self.data.xmat[self._front].reshape(3, 3)
        return self.data.xpos[self._front].copy(), math.atan2(xmat[1, 0], xmat[0, 0])

    def lip_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._lip].copy()

    def joint(self, name: str) -> float:
        return float(self.data.qpos[self._hyd_q[HYDRAULICS.index(name)]])

    def bucket_pitch(self) -> float:
        """Bucket floor angle to the ground, rad (0 level, > 0 curled back, < 0 tipped forward)."""
        x = self.data.xmat[self._bucket].reshape(3, 3)[:, 0]
        return math.atan2(float(x[2]), float(math.hypot(x[0], x[1])))

    def forward_speed(self) -> float:
        _, yaw = self.front_pose()
        v = self.data.qvel[0:2]
        return float(v[0] * math.cos(yaw) + v[1] * math.sin(yaw))

    def bucket_fill(self) -> float:
        """Material in the bucket, kg, measured from the simulation."""
        return self.soil.bucket_mass()

    def _state_obs(self) -> np.ndarray:
        d = self.data
        pos, yaw = self.front_pose()
        forces = d.actuator_force[self._valves] / 1000.0
        odometry = float(d.qpos[self._wheel_q].mean()) * WHEEL_R
        proprio = np.concatenate(
            [
                d.qpos[self._hyd_q],
                d.qvel[self._hyd_d],
                d.qvel[self._wheel_d],
                forces,
                [odometry, pos[0], pos[1], math.sin(yaw), math.cos(yaw), self.forward_speed()],
            ]
        )
        return np.concatenate([proprio, self._task_obs()]).astype(np.float32)

    def _task_obs(self) -> np.ndarray:
        return np.zeros(0)

    def _info(self, completed: int, *, unstable: bool) -> dict[str, Any]:
        info = super()._info(completed, unstable=unstable)
        info["bucket_fill"] = self.bucket_fill()
        info["spilled"] = self.soil.spilled_mass()
        return info

    # ---------------------------------------------------------------- state
    def _extra_state(self) -> np.ndarray:
        return np.concatenate([self.soil.state(), self._look])

    def _set_extra_state(self, extra: np.ndarray) -> None:
        n = self.soil.state_size()
        self.soil.set_state(extra[:n])
        self._look = np.array(extra[n : n + LOOK_SIZE], dtype=np.float64)
        apply_look(self.model, self._look, self.season)
        # the physics state was restored (and forwarded) before the heightfield and the particles' collision
        # flags: forward again so contacts, and so the next step, see them
        mujoco.mj_forward(self.model, self.data)

    # ---------------------------------------------------------------- rendering
    def _sync_renderers(self) -> None:
        """Upload the heightfield to the GL contexts when the soil changed it (collisions see it at once)."""
        for r in (self._obs_renderer, self._render_renderer):
            r.sync_hfield(self.soil.hfield_id, self.soil.version)

    def _get_obs(self):
        if self.obs_mode != "state":
            self._sync_renderers()
        return super()._get_obs()

    def render(self) -> np.ndarray | None:
        self._sync_renderers()
        return super().render()

    def camera_frame(self) -> np.ndarray:
        self._sync_renderers()
        return super().camera_frame()
