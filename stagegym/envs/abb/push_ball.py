"""Push a Ball: push a ball to a target spot with the closed gripper (BODA paper, task "P.aB.")."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from stagegym.envs.abb import push_kernels as K
from stagegym.envs.abb.base import PROP_CONAFFINITY, PROP_CONTYPE, AbbDeskEnv, add_target_marker, desk_task, wrap_angle
from stagegym.envs.abb.expert import CLOSED, Phase, ScriptedExpert
from stagegym.spec import Stage

BALL_R = 0.025
PUSH_Z = 0.022  # tool height while pushing: jaw tips 8 mm above the desk, level with the ball's centre
BACKOFF = BALL_R + 0.035  # start pose: tool this far behind the ball's centre, on the line to the target
TARGET_TOL = 0.025
START_TOL = 0.012
RETRACT_Z = 0.12
COAST_TAU = 0.13  # s, decay time of a free-rolling ball's speed (measured on this model)


class PushBallEnv(AbbDeskEnv):
    """Push a Ball with the ABB YuMi arm: move to the start pose behind the ball, push it onto the target spot, retract.

    The ball is a free rigid sphere (slide x/y/z + ball joint, with rolling resistance modelled by
    damping on its rotation); it rolls when struck and stops on its own.

    ## Action
    See :class:`~stagegym.envs.abb.base.AbbDeskEnv` (``ee``: 5-D tool deltas + grip).

    ## Observation (state)
    25 arm terms, then ball position (3) and linear velocity (3), target position (3), start position
    of the ball (3): 37 in all.

    ## Reward
    ``sparse``: +1 per stage completed. ``dense``: potential-based shaping on stage progress.

    ## Stages
    | # | name | done when |
    |---|------|-----------|
    | 0 | start_pose | jaws closed, tool within 1.2 cm of the start pose (6 cm behind the ball on the ball-target line, at push height), ball not yet moved |
    | 1 | push | ball at rest within 2.5 cm of the target, and the tool right behind it (0-9 cm behind along the push line, within 3 cm of it, at push height): the arm pushed it there |
    | 2 | retract | tool raised >= 12 cm above the desk with the ball still on the target |

    ## Version history
    * v0: first release.
    """

    task = desk_task(
        "PushBall",
        (
            Stage("start_pose", "jaws closed, tool within 1.2 cm of the pose 6 cm behind the ball on the ball-target line"),
            Stage("push", "ball at rest within 2.5 cm of the target with the tool right behind it on the push line"),
            Stage("retract", "tool raised at least 12 cm above the desk, ball still on the target"),
        ),
        max_episode_steps=200,
    )
    task_obs_dim = 12

    @classmethod
    def _batched_hooks(cls) -> type:
        from stagegym.envs.abb.batched import PushBatchedHooks  # imports the vector env: only when batched

        return PushBatchedHooks

    # ---------------------------------------------------------------- model
    def _add_props(self, spec: mujoco.MjSpec) -> None:
        ball = spec.worldbody.add_body(name="ball", pos=[0.0, 0.0, BALL_R])
        for axis, name in (([1, 0, 0], "ball_x"), ([0, 1, 0], "ball_y"), ([0, 0, 1], "ball_z")):
            ball.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, damping=0.005)
        # rolling resistance: a rubber ball on a wooden desk stops within a few centimetres
        ball.add_joint(name="ball_rot", type=mujoco.mjtJoint.mjJNT_BALL, damping=4e-4)
        ball.add_geom(
            name="ball_geom",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[BALL_R, 0.0, 0.0],
            mass=0.06,
            rgba=[0.85, 0.12, 0.12, 1.0],
            # the ball's smooth surface sets the friction with the jaws and the desk (priority over
            # the grippy jaw pads, which would otherwise clamp its rolling and make it hop)
            friction=[0.3, 0.005, 0.0001],
            priority=2,
            condim=3,
            contype=PROP_CONTYPE,
            conaffinity=PROP_CONAFFINITY,
        )
        add_target_marker(spec, "ball_target", [((0.0, 0.0, 0.0006), (TARGET_TOL, TARGET_TOL, 0.0005))], rgba=(0.15, 0.7, 0.3, 0.6))
        spec.geom("ball_target_0").type = mujoco.mjtGeom.mjGEOM_CYLINDER

    def _bind_task(self) -> None:
        self._ball = self.model.body("ball").id
        self._ball_geoms = self._body_geoms("ball")
        self._ball_qadr = self.model.joint("ball_x").qposadr[0]  # x, y, z slides are consecutive
        self._ball_dadr = self.model.joint("ball_x").dofadr[0]
        self._target_mocap = self.model.body("ball_target").mocapid[0]
        ids = np.zeros(6, dtype=np.int64)
        ids[K.P_BALL], ids[K.P_BALL_DOF], ids[K.P_TARGET] = self._ball, self._ball_dadr, self._target_mocap
        ids[K.P_TCP], (ids[K.P_FINGER_L], ids[K.P_FINGER_R]) = self.arm.h.tcp, self.arm.h.finger_qpos
        consts = {"TARGET_TOL": TARGET_TOL, "START_TOL": START_TOL, "RETRACT_Z": RETRACT_Z, "PUSH_Z": PUSH_Z}
        self._push_ids, self._push_consts = ids, np.array([consts[c] for c in K.P_CONSTS])
        d = self.data
        #: one-row views of the data the stage kernels read (``stagegym.envs.abb.push_kernels.push_predicate``)
        self._stage_rows = (d.qpos[None], d.qvel[None], d.xpos[None], d.mocap_pos[None], d.site_xpos[None])
        self._task_out_rows, self._row0 = self._task_out[None], np.zeros(1, dtype=np.int64)
        self.use_task_row(np.zeros((1, 7)))
        #: a subclass with its own shaping gets the potential from it (StageEnv's), not from the kernel
        self._own_progress = type(self)._stage_progress is not PushBallEnv._stage_progress

    def use_task_row(self, row: np.ndarray) -> None:
        """Keep the episode's constants (the ball's start, the push line and the start pose: ``push_kernels.P_SX``..)
        in ``row``, a (1, 7) array (the batched vector env passes a row of its own array; the values move along)."""
        old = self.__dict__.get("_task_row")
        if old is not None:
            row[:] = old
        self._task_row = row
        self._start = row[0, :3]
        d = self.data
        self._stage_args = (*self._stage_rows, row, self._push_ids, self._push_consts)
        self._task_obs_args = (d.qvel[None], d.xpos[None], d.mocap_pos[None], row, self._push_ids)

    def _reset_task(self, rng: np.random.Generator) -> None:
        ball_xy = np.array([rng.uniform(0.3, 0.36), rng.uniform(-0.08, 0.08)])
        angle = rng.uniform(-0.8, 0.8)
        dist = rng.uniform(0.1, 0.15)
        target_xy = ball_xy + dist * np.array([np.cos(angle), np.sin(angle)])
        # the ball body sits at z = BALL_R; its slide joints hold the offset from there
        q = self._ball_qadr
        self.data.qpos[q : q + 3] = [*ball_xy, 0.0]
        self.data.mocap_pos[self._target_mocap] = [*target_xy, 0.0]
        self._start[:] = (*ball_xy, BALL_R)
        self._set_push_frame()

    # ---------------------------------------------------------------- readings
    def ball_pos(self) -> np.ndarray:
        return self.data.xpos[self._ball].copy()

    def ball_vel(self) -> np.ndarray:
        d = self._ball_dadr
        return self.data.qvel[d : d + 3].copy()

    def target_pos(self) -> np.ndarray:
        return self.data.mocap_pos[self._target_mocap].copy()

    def push_dir(self) -> np.ndarray:
        """Unit vector from the ball's start to the target (the push line), in the desk plane."""
        v = self.target_pos()[:2] - self._start[:2]
        return v / max(float(np.linalg.norm(v)), 1e-9)

    def start_pose(self) -> np.ndarray:
        return np.array([*(self._start[:2] - BACKOFF * self.push_dir()), PUSH_Z])

    def _task_obs(self) -> np.ndarray:
        return np.concatenate([self.ball_pos(), self.ball_vel(), self.target_pos(), self._start])

    def _task_obs_into(self, out: np.ndarray) -> None:
        # ball position and velocity, target, start: the batched vector env's kernel, on one-row views
        rows = self._task_out_rows if out is self._task_out else out[None]
        K.push_task_obs(self._row0, rows, *self._task_obs_args)

    def _task_extra_state(self) -> np.ndarray:
        return self._start.copy()

    def _set_task_extra_state(self, extra: np.ndarray) -> None:
        self._start[:] = extra[:3]
        self._set_push_frame()

    # ---------------------------------------------------------------- stages
    # These run every step: compiled kernels on one-row views of the data, the very code the batched vector env
    # runs on the rows of its batch (stagegym.envs.abb.push_kernels.push_track), so both track stages bit for bit.
    def _set_push_frame(self) -> None:
        """The push line's unit vector and the start pose's x, y into the task row: fixed for an episode (start
        and target do not move), set at reset and set_state."""
        tx, ty, _ = self.data.mocap_pos[self._target_mocap].tolist()
        sx, sy, _ = self._start.tolist()
        vx, vy = tx - sx, ty - sy
        norm = max(math.hypot(vx, vy), 1e-9)
        ux, uy = vx / norm, vy / norm
        self._task_row[0, K.P_UX :] = (ux, uy, sx - BACKOFF * ux, sy - BACKOFF * uy)

    def _ball_err(self) -> float:
        """The ball's distance to the target in the desk plane (what ``push`` and ``retract`` ask of it)."""
        bx, by, _ = self.data.xpos[self._ball].tolist()
        tx, ty, _ = self.data.mocap_pos[self._target_mocap].tolist()
        return math.hypot(bx - tx, by - ty)

    def _stage_predicate(self, stage: int) -> bool:
        return K.push_predicate(stage, 0, *self._stage_args)

    def _stage_progress(self, stage: int) -> float:
        return K.push_progress(stage, 0, *self._stage_args)

    def _compute_potential(self) -> float:
        if self._own_progress:
            return super()._compute_potential()
        return K.push_potential(self._stage, self._num_stages, 0, *self._stage_args)

    class Expert(ScriptedExpert):
        """Scripted Push a Ball expert: go behind the ball, push it along the line, lift away.

        Mistakes:
            ``short``: the same push motion, stopped 6 cm before the target, so the ball stops
            short (the right action without the outcome: ``push`` fails).
            ``knock``: the ball is struck hard and rolls on alone while the arm is raised out of the
            way (the ball can reach the target, but the arm is not where a push leaves it:
            ``push`` fails).
        """

        MISTAKES = {"short": "push stopped 6 cm short of the target", "knock": "ball struck and left to roll"}
        MISTAKE_STAGE = {"short": 1, "knock": 1}

        def build_phases(self) -> list[Phase]:
            env: PushBallEnv = self.env
            stop_short = 0.06 if self.mistake == "short" else 0.0
            state = {"u": env.push_dir()}
            yaw = wrap_angle(float(np.arctan2(env.push_dir()[1], env.push_dir()[0])) + np.pi / 2, np.pi)

            def above_start():
                p = env.start_pose()
                p[2] = 0.07
                return p, yaw, CLOSED

            def start():
                return env.start_pose(), yaw, CLOSED

            def push():
                # Keep the tool on the line through the ball and its goal (the target, less
                # ``stop_short``), just behind the ball, leading it by a distance that shrinks near
                # the goal so the ball arrives slowly and does not roll past.
                ball = env.ball_pos()[:2]
                goal = env.target_pos()[:2] - stop_short * env.push_dir()
                to_goal = goal - ball
                dist = float(np.linalg.norm(to_goal))
                if dist > 0.02:
                    state["u"] = to_goal / dist
                u = state["u"]
                if float(to_goal @ u) < 0.002:  # at or past the goal: stop following the ball
                    return env.arm.target_pos.copy(), yaw, CLOSED
                lead = min(0.35 * float(to_goal @ u), 0.01)
                p = ball - (BALL_R + 0.008) * u + lead * u
                return np.array([*p, PUSH_Z]), yaw, CLOSED

            def pushed() -> bool:
                # done once the ball rests at its goal, or has rolled past it (pushing on would
                # only drive it further away)
                goal = env.target_pos()[:2] - stop_short * env.push_dir()
                to_goal = goal - env.ball_pos()[:2]
                arrived = float(np.linalg.norm(to_goal)) < 0.012 or float(to_goal @ state["u"]) < 0.0
                return arrived and float(np.linalg.norm(env.ball_vel())) < 0.02

            def strike():
                ball = env.ball_pos()[:2]
                u = env.push_dir()
                return np.array([*(ball - (BALL_R + 0.008) * u + 0.02 * u), PUSH_Z]), yaw, CLOSED

            def will_reach() -> bool:
                # The ball's speed decays with a time constant of about COAST_TAU once it rolls
                # free, so it comes to rest near ``ball + v * COAST_TAU``: let go when that point
                # reaches the target.
                u = env.push_dir()
                rest = env.ball_pos()[:2] + env.ball_vel()[:2] * COAST_TAU
                return float((env.target_pos()[:2] - rest) @ u) <= 0.0

            def get_away():
                p = env.arm.tcp_pos()
                p[:2] -= 0.03 * env.push_dir()
                p[2] = 0.1
                return p, yaw, CLOSED

            def lift(z: float):
                def target():
                    p = env.arm.target_pos.copy()
                    p[2] = z
                    return p, yaw, CLOSED

                return target

            phases = [
                Phase("above_start", above_start, tol=0.01, max_steps=60),
                Phase("to_start", start, tol=0.004, min_steps=2, max_steps=40, speed=0.6),
            ]
            if self.mistake == "knock":
                phases += [
                    Phase("strike", strike, tol=None, max_steps=40, until=will_reach, speed=1.0),
                    Phase("get_away", get_away, tol=None, min_steps=3),
                    Phase("wait", lift(0.1), tol=None, min_steps=30),
                ]
            else:
                phases += [Phase("push", push, tol=None, max_steps=120, until=pushed, speed=0.3)]
            phases += [Phase("retract", lift(0.16), tol=0.01, max_steps=30)]
            return phases
