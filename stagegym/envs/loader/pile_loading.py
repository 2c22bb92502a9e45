"""Pile Loading: drive up to a granular pile, fill the bucket, lift the boom (pile-loading paper, 001)."""

from __future__ import annotations

import math

import numpy as np

from stagegym.envs.experts import expert_args
from stagegym.envs.loader.machine import CAMERAS, LoaderEnv
from stagegym.spec import Stage, TaskSpec

#: bucket fill that counts as loaded: 40 % of a 0.25 m^3 heaped bucket
FILL_VOLUME = 0.10
LIFT_Z = 1.5  #: cutting-edge height of a raised boom, m
TOE_H = 0.1  #: heap height that counts as the pile's edge, m
HOLD_PITCH = 0.25  #: a bucket curled back at least this much (rad) holds its load
AHEAD = 0.2  #: where the heap in front of the cutting edge is read, m


class PileLoadingEnv(LoaderEnv):
    """Pile Loading with a compact wheel-loader: drive up to the pile, fill the bucket, lift the boom.

    The pile is a ridge of granular material (0.8-1.1 m high, its length and the angle of repose drawn per
    episode); the machine starts 1-5 m from its edge, roughly facing it, bucket empty and level, boom low.
    Material really enters the bucket: see :mod:`stagegym.envs.loader.soil`.

    ## Action
    See :class:`~stagegym.envs.loader.machine.LoaderEnv`: ``[throttle, steering, boom, bucket]``.

    ## Observation (state)
    22 machine terms, then the pile's centre in the front frame (forward, left; m): 24 in all.

    ## Reward
    ``sparse``: +1 per stage completed. ``dense``: potential-based shaping on stage progress.

    ## Stages
    | # | name | done when |
    |---|------|-----------|
    | 0 | approach | cutting edge below 0.3 m and at the pile (heap >= 0.1 m high 0.2 m ahead of it) |
    | 1 | fill | at least 0.1 m^3 of material in the bucket (150-180 kg by season) and the bucket curled back >= 0.25 rad |
    | 2 | lift | cutting edge raised >= 1.5 m with the load still in the bucket (terminal) |

    ## Info
    Besides the ground truth of every env: ``bucket_fill`` (kg in the bucket) and ``spilled`` (kg that fell out
    of the bucket and came to rest), both measured from the simulation.

    ## Version history
    * v0: first release.
    """

    task = TaskSpec(
        name="PileLoading",
        robot="avant_635",
        stages=(
            Stage("approach", "cutting edge lowered (below 0.3 m) and at the pile (heap >= 0.1 m high 0.2 m ahead of it)"),
            Stage("fill", "at least 0.1 m^3 of material in the bucket and the bucket curled back >= 0.25 rad"),
            Stage("lift", "cutting edge raised to >= 1.5 m with >= 0.1 m^3 still in the bucket"),
        ),
        max_episode_steps=400,
        control_hz=10.0,
        cameras=CAMERAS,
        presentation_camera="site_cam",
        paper="pile loading (001)",
    )
    task_obs_dim = 2
    #: distance from the ridge to the pile's edge, m (drawn per episode; 0 until the first reset)
    _toe: float = 0.0

    # ---------------------------------------------------------------- episode
    def _reset_task(self, rng: np.random.Generator) -> None:
        soil = self.soil
        height = rng.uniform(0.8, 1.1)
        half_length = rng.uniform(0.3, 0.7)
        slope = math.tan(math.radians(self.season.material.repose_deg + rng.uniform(-3.0, 0.0)))
        gx, gy = soil.cell_xy()
        ridge = np.hypot(gx, np.maximum(np.abs(gy) - half_length, 0.0))
        heights = np.minimum(height, slope * (height / slope + 0.15 - ridge))
        # lumps on the surface: a heap is never a perfect cone
        for _ in range(4):
            kx, ky, phase = rng.uniform(2.0, 6.0), rng.uniform(2.0, 6.0), rng.uniform(0, 2 * np.pi)
            heights += 0.025 * np.cos(kx * gx + ky * gy + phase) * (heights > 0.05)
        soil.reset(np.zeros(2), np.maximum(heights, 0.0))
        self._toe = height / slope + 0.15  # distance from the ridge to the pile's edge
        yaw = rng.uniform(-0.2, 0.2)
        gap = rng.uniform(1.0, 5.0)
        lateral = rng.uniform(-0.4, 0.4)
        lip_reach = 2.23  # articulation joint to the cutting edge, bucket low and level
        x = -self._toe - gap - lip_reach * math.cos(yaw)
        y = lateral - lip_reach * math.sin(yaw)
        self._place_machine(x, y, yaw, steer=rng.uniform(-0.05, 0.05))

    # ---------------------------------------------------------------- readings
    def fill_target(self) -> float:
        """The bucket fill of the ``fill`` stage, kg (0.1 m^3 of this season's material)."""
        return FILL_VOLUME * self.season.material.density

    def pile_centre_local(self) -> np.ndarray:
        pos, yaw = self.front_pose()
        rel = self.soil.centre - pos[:2]
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])

    def _task_obs(self) -> np.ndarray:
        return self.pile_centre_local()

    def _extra_state(self) -> np.ndarray:
        return np.concatenate([super()._extra_state(), [self._toe]])

    def _set_extra_state(self, extra: np.ndarray) -> None:
        super()._set_extra_state(extra[:-1])
        self._toe = float(extra[-1])

    # ---------------------------------------------------------------- stages
    def heap_ahead(self, distance: float = AHEAD) -> float:
        """Height of the heap ``distance`` ahead of the cutting edge (default 0.2 m, past the soil the bucket is
        cutting), m."""
        rot = self.data.xmat[self._bucket].reshape(3, 3)
        forward = rot[:2, 0] / max(float(np.hypot(*rot[:2, 0])), 1e-9)
        return self.soil.surface_at(self.lip_pos()[:2] + distance * forward)

    def _lip_in_pile(self) -> bool:
        return self.lip_pos()[2] < 0.3 and self.heap_ahead() >= TOE_H

    def _loaded(self) -> bool:
        return self.bucket_fill() >= self.fill_target() - 1e-9

    def _stage_predicate(self, stage: int) -> bool:
        if stage == 0:
            return self._lip_in_pile()
        if stage == 1:
            return self._loaded() and self.bucket_pitch() >= HOLD_PITCH
        return self._loaded() and self.lip_pos()[2] >= LIFT_Z

    def _stage_progress(self, stage: int) -> float:
        lip = self.lip_pos()
        if stage == 0:
            gap = max(float(np.hypot(*(lip[:2] - self.soil.centre))) - self._toe, 0.0)
            return (1.0 - math.tanh(gap / 2.0)) * (0.5 + 0.5 * float(lip[2] < 0.3))
        if stage == 1:
            return min(self.bucket_fill() / self.fill_target(), 1.0) * 0.9 + 0.1 * float(self.bucket_pitch() >= HOLD_PITCH)
        return float(self._loaded()) * min(max(lip[2], 0.0) / LIFT_Z, 1.0)

    def expert(self, noise: float = 0.0, mistake: str | None = None, seed: int | None = None) -> Operator:
        """The scripted operator of this episode (make it after ``reset``); see :class:`Operator`."""
        return self.Expert(self, noise=noise, mistake=mistake, seed=seed)


class Operator:
    """A scripted wheel-loader operator, closed loop on the simulation: drive to the pile with the bucket low and
    level, crowd into the pile while curling the bucket, back off with the bucket curled, raise the boom.

    Operator variability (drawn per episode): driving speed, how much throttle is kept while filling, how fast the
    bucket is curled and how much material is aimed for, so demonstrations are not all alike.

    Mistakes:
        ``short``: drives up slowly and brakes as the bucket reaches the pile's edge instead of crowding into it,
        then runs the scoop motion (curl, lift) there (the right motions without the outcome: ``fill`` fails).
        ``dump``: fills properly, then tips the bucket forward while lifting and loses the load (``lift`` fails).
        ``raise_empty``: stops 0.8-2 m before the pile (or where it starts, if nearer) and curls and raises the
        empty bucket there: the look of the ``lift`` stage without the approach or a load (``approach`` fails).
        A planner on a reward that never saw this raised an empty bucket where it stood.
    """

    MISTAKES = {
        "short": "drives up slowly and brakes at the pile's edge, then curls and lifts there",
        "dump": "tips the load out while lifting",
        "raise_empty": "stops 0.8-2 m before the pile and curls and lifts the empty bucket there",
    }
    MISTAKE_STAGE = {"short": 1, "dump": 2, "raise_empty": 0}

    def __init__(self, env: PileLoadingEnv, noise: float = 0.0, mistake: str | None = None, seed: int | None = None) -> None:
        self.noise, self.rng = expert_args(env, noise, mistake, self.MISTAKES, seed)
        self.env, self.mistake = env, mistake
        r = self.rng
        self.drive_throttle = r.uniform(0.55, 0.85)
        self.fill_throttle = r.uniform(0.35, 0.8)
        self.curl_rate = r.uniform(0.2, 0.4)
        self.boom_rate = r.uniform(0.1, 0.3)
        self.depth = r.uniform(0.45, 0.7)  # heap height at the cutting edge where scooping starts, m
        self.stop_gap = r.uniform(0.8, 2.0)  # the ``raise_empty`` mistake: where it stops short of the pile, m
        self.aim = r.uniform(1.4, 2.0)  # target fill, in multiples of the stage threshold
        self.phase = "approach"
        self.steps = 0

    @property
    def target_stage(self) -> int | None:
        return None if self.mistake is None else self.MISTAKE_STAGE[self.mistake]

    def _steer_to(self, point: np.ndarray) -> float:
        env = self.env
        pos, yaw = env.front_pose()
        heading = math.atan2(point[1] - pos[1], point[0] - pos[0])
        err = (heading - yaw + math.pi) % (2 * math.pi) - math.pi
        want = float(np.clip(2.0 * err, -0.6, 0.6))
        return float(np.clip((want - env.joint("steer")) / 0.2, -1.0, 1.0))

    def _level(self, pitch: float) -> float:
        return float(np.clip((pitch - self.env.bucket_pitch()) / 0.15, -1.0, 1.0))

    def act(self, obs=None) -> np.ndarray:
        del obs  # the operator reads the simulator
        env = self.env
        self.steps += 1
        throttle = steer = boom = bucket = 0.0
        fill = env.bucket_fill()
        target = self.aim * env.fill_target()
        if self.phase == "approach":
            throttle = self.drive_throttle if self.mistake != "short" else 0.4
            steer = self._steer_to(env.soil.centre)
            # carry the bucket a hand above the ground, lower it just before the pile
            near = float(np.hypot(*(env.lip_pos()[:2] - env.soil.centre))) - env._toe < 0.8
            boom = float(np.clip(((0.01 if near else 0.06) - env.joint("boom")) / 0.05, -1.0, 1.0))
            bucket = self._level(-0.03)
            gap = float(np.hypot(*(env.lip_pos()[:2] - env.soil.centre))) - env._toe
            if self.mistake == "raise_empty" and gap < self.stop_gap:
                self.phase, self.steps = "curl", 0  # the whole lift motion, with nothing in the bucket
            elif env.heap_ahead() >= TOE_H or (self.mistake == "short" and env.heap_ahead(AHEAD + 0.05) >= TOE_H):
                self.phase, self.steps = "crowd", 0
        elif self.phase == "crowd":
            # push the level bucket into the pile until it is deep in (or stalls)
            throttle = self.fill_throttle if self.mistake != "short" else -0.8  # ``short`` brakes at the edge
            steer = self._steer_to(env.soil.centre)
            bucket = self._level(-0.03)
            deep = env.soil.surface_at(env.lip_pos()[:2]) >= self.depth
            stalled = self.steps > 6 and abs(env.forward_speed()) < 0.05
            if fill >= target:
                self.phase, self.steps = "curl", 0
            elif deep or stalled or self.steps > 30 or (self.mistake == "short" and self.steps >= 2):
                self.phase, self.steps = "scoop", 0
        elif self.phase == "scoop":
            # keep crowding while curling the bucket and easing the boom up the face
            throttle = -0.3 if self.mistake == "short" else self.fill_throttle
            steer = self._steer_to(env.soil.centre)
            bucket = self.curl_rate
            boom = self.boom_rate
            if fill >= target or env.bucket_pitch() > 0.6 or self.steps > 40:
                self.phase, self.steps = "curl", 0
        elif self.phase == "curl":
            throttle = 0.0 if self.mistake in ("short", "raise_empty") else 0.1
            bucket = self._level(0.75)
            boom = 0.2
            if env.bucket_pitch() > 0.7 or self.steps > 20:
                self.phase, self.steps = "lift", 0
        elif self.phase == "lift":
            throttle = -0.3 if self.steps < 15 else 0.0
            boom = 1.0
            if self.mistake == "dump" and env.stage >= 2 and env.lip_pos()[2] > 0.6 and env.bucket_pitch() > -0.5:
                boom = 0.0  # tips the load out before lifting on
                bucket = -1.0
            else:
                bucket = self._level(-0.6 if self.mistake == "dump" else 0.75)
            if env.lip_pos()[2] >= 1.7 or self.steps > 60:
                self.phase, self.steps = "hold", 0
        else:
            bucket = self._level(0.75)
        action = np.array([throttle, steer, boom, bucket])
        if self.noise > 0:
            action += self.rng.normal(0.0, self.noise, size=4)
        if env.telescopic:
            action = np.append(action, 0.0)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


PileLoadingEnv.Expert = Operator
