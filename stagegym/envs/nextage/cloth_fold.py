"""Cloth Fold: grab a corner of a cloth, fold it over onto the opposite corner, release and return home
(the cloth-folding paper, 002)."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from stagegym.envs.experts import expert_args
from stagegym.envs.nextage.cloth import SHEET_Z
from stagegym.envs.nextage.robot import CAMERAS, HOME, NextageEnv
from stagegym.envs.nextage.teleop import END, HOVER, LEVELS, MANUAL, Teleop
from stagegym.spec import Stage, TaskSpec

FOLD_REACH = 0.2  #: a corner laid within this fraction of the cloth's diagonal of the opposite corner is folded
LAID_Z = 0.03  #: a corner lower than this over the sheet lies on the table (or on the cloth), m
HOME_TOL = 0.15  #: every arm joint within this of the home pose counts as home, rad
ARC = 0.10  #: the carry's height half way over, m (the operator's own varies +-15 %)
OPENED = 0.03  #: a hand opened at least this much (each finger, m) has let go

#: the scripted operator's failure modes (the negatives reward models must reject)
MISTAKES: dict[str, str] = {
    "miss": "picks the grasp point 6 cm off the corner, off the cloth, then goes through the fold (the motion without the grab)",
    "drop": "opens the hand halfway over: the corner falls back short of the fold",
    "short": "lays the corner down halfway to the opposite one: a fold that does not reach",
    "stay": "folds but never presses END: the hand stays on the cloth, the robot away from home",
}
#: the stage each mistake fails
TARGETS: dict[str, int] = {"miss": 0, "drop": 1, "short": 1, "stay": 2}


class ClothFoldEnv(NextageEnv):
    """Cloth Fold with the Nextage Open: a diagonal fold of a cloth lying on the table.

    The cloth (its type, size, colour, stiffness, pose) is drawn per episode from the trained or the held-out
    cloth types (``cloth=``, see :mod:`stagegym.envs.nextage.cloth`).

    ## Action, Observation
    See :class:`~stagegym.envs.nextage.robot.NextageEnv`; the state observation adds the cloth's four corners
    (world, m): 32 + 12 = 44 terms.

    ## Reward
    ``sparse``: +1 per stage completed. ``dense``: potential-based shaping on stage progress.

    ## Stages
    | # | name | done when |
    |---|------|-----------|
    | 0 | grab | a hand holds the cloth (both fingertips on it, pinch: attached) at least 2 cm above the table |
    | 1 | fold | a corner lies (below 3 cm) within 0.2 diagonals of the opposite corner, and no hand holds the cloth |
    | 2 | return | both hands open, every arm joint within 0.15 rad of the home pose, and the fold still holds (terminal) |

    ## Info
    Besides the ground truth of every env: ``grabbed`` and ``folded`` (the paper's performed behaviours: the
    stage predicates of grab, latched once seen, and fold, now), ``area_ratio`` (the cloth's top-down area now
    over its area at reset; a diagonal fold gives ~0.5) and ``area_changed`` (``1 - area_ratio``, the paper's
    area changed rate), and ``command`` is absent: commands belong to demonstrations (``stagegym teleop``).

    ## Version history
    * v0: first release.
    """

    task = TaskSpec(
        name="ClothFold",
        robot="nextage_open",
        stages=(
            Stage("grab", "a hand holds the cloth at least 2 cm above the table"),
            Stage("fold", "a corner laid within 0.2 cloth diagonals of the opposite corner, released"),
            Stage("return", "hands open, arms within 0.15 rad of the home pose, the fold still in place"),
        ),
        max_episode_steps=250,
        control_hz=10.0,
        cameras=CAMERAS,
        presentation_camera="front",
        paper="cloth folding (002)",
    )
    task_obs_dim = 12
    _area0: float = 1.0  #: the cloth's top-down area at reset, m^2 (the area ratio's denominator)

    def _reset_task(self, rng: np.random.Generator) -> None:
        del rng
        mujoco.mj_kinematics(self.model, self.data)  # the laid-out vertices' positions, for the area
        self._area0 = self.cloth.footprint()

    # ---------------------------------------------------------------- stages
    def diagonal(self) -> float:
        """The cloth's rest diagonal, m."""
        return float(np.hypot(*self._draw[1:3]))

    def _gaps(self) -> np.ndarray:
        """Each corner's top-down distance to its diagonally opposite corner, over the diagonal."""
        c = self.cloth.corner_positions()
        return np.linalg.norm(c[:, :2] - c[::-1, :2], axis=1) / self.diagonal()

    def fold_gap(self) -> float:
        """The smallest top-down distance of a corner to its diagonally opposite corner, over the diagonal."""
        return float(self._gaps().min())

    def folded(self) -> bool:
        gaps = self._gaps()
        laid = self.cloth.corner_positions()[:, 2] <= SHEET_Z + LAID_Z
        return bool(np.any((gaps <= FOLD_REACH) & laid)) and not (self.holding(0, 0.0) or self.holding(1, 0.0))

    def at_home(self) -> bool:
        q = self.motor_signals()
        return bool(np.max(np.abs(q[:12] - HOME)) <= HOME_TOL and np.all(q[12:] >= OPENED))

    def _stage_predicate(self, stage: int) -> bool:
        if stage == 0:
            return self.holding(0) or self.holding(1)
        if stage == 1:
            return self.folded()
        return self.at_home() and self.folded() and not any(len(self.held_vertices(h)) for h in range(2))

    def _stage_progress(self, stage: int) -> float:
        if stage == 0:
            corners = self.cloth.corner_positions()
            reach = min(float(np.min(np.linalg.norm(corners - self.tcp(h), axis=1))) for h in range(2))
            return 0.9 * max(0.0, 1.0 - reach / 0.4)
        if stage == 1:
            return max(0.0, 1.0 - self.fold_gap()) * 0.9
        err = float(np.max(np.abs(self.motor_signals()[:12] - HOME)))
        return max(0.0, 1.0 - err / 1.5) * 0.9

    def disturb(self, shift: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0) -> None:
        """Move the cloth as a person at the table would (the paper's reiteration test): shift it by ``shift``
        (m) and turn it by ``yaw`` (rad) about its centre, on the table and at rest; a hand holding it lets go.
        Stage progress is kept (the episode goes on), so a policy must notice and do the work again."""
        self._release_all()
        v = self.cloth.vertices()
        centre = v[:, :2].mean(axis=0)
        c, s = math.cos(yaw), math.sin(yaw)
        xy = (v[:, :2] - centre) @ np.array([[c, s], [-s, c]]) + centre + np.asarray(shift, dtype=np.float64)
        self.cloth.place(np.column_stack([xy, v[:, 2]]))
        mujoco.mj_forward(self.model, self.data)
        self._tick += 1

    # ---------------------------------------------------------------- obs and info
    def _task_obs(self) -> np.ndarray:
        return self.cloth.corner_positions().ravel()

    def _fold_info(self) -> dict[str, Any]:
        ratio = self.cloth.footprint() / max(self._area0, 1e-9)
        return {"grabbed": bool(self._stages_done[0]), "folded": self.folded(), "area_ratio": ratio, "area_changed": 1.0 - ratio}

    def _info(self, completed: int, *, unstable: bool) -> dict[str, Any]:
        return {**super()._info(completed, unstable=unstable), **self._fold_info()}

    def _extra_state(self) -> np.ndarray:
        return np.concatenate([super()._extra_state(), [self._area0]])

    def _set_extra_state(self, extra: np.ndarray) -> None:
        self._area0 = float(extra[-1])
        super()._set_extra_state(extra[:-1])

    # ---------------------------------------------------------------- expert
    def expert(self, noise: float = 0.0, mistake: str | None = None, seed: int | None = None) -> FoldOperator:
        return self.Expert(self, noise=noise, mistake=mistake, seed=seed)


class FoldOperator:
    """The scripted operator of Cloth Fold, at the three teleoperation levels.

    automatic: picks the near corner (on the side of the hand that does it), grasp point aimed by eye (a few
    mm off), fingers closing across the diagonal; manual: carries the corner over the cloth to the opposite
    corner with an uneven hand (speed drawn per episode, a wobble, short pauses) and lays it down; END:
    releases and returns home. :attr:`level` is the level of the last action (``LEVELS[level]``).

    ``retry`` (0 by default: the plain operator): the share of episodes whose first grasp point is misjudged,
    3.5-5 cm out beyond the corner, off the cloth; after the lift the operator sees the cloth did not come up,
    opens the hand and grasps again at the corner (a demonstrated recovery from a missed grasp).
    ``relay`` (0 by default): the share of episodes where the corner is laid short, 55-80 % of the way, and let
    go; the operator then grasps it again where it lies and carries it the rest of the way (a demonstrated
    recovery from a fold that does not reach). :attr:`mistake_span` is ``(first, end)``, the steps (0-based
    action indices) of the demonstrated mistake, what a learner should not imitate (the approach to the
    misjudged point; the short carry, lay and release), or None.
    """

    MISTAKES = MISTAKES

    def __init__(self, env: ClothFoldEnv, noise: float = 0.0, mistake: str | None = None, seed: int | None = None, retry: float = 0.0,
                 relay: float = 0.0) -> None:  # fmt: skip
        for name, share in (("retry", retry), ("relay", relay)):
            if not 0.0 <= float(share) <= 1.0:
                raise ValueError(f"FoldOperator: {name} is a share of episodes, in [0, 1]; got {share}.")
        self.noise, self.rng = expert_args(env, noise, mistake, self.MISTAKES, seed)
        self.env, self.mistake = env, mistake
        rng = self.rng
        self.target_stage = TARGETS[mistake] if mistake is not None else None
        self.teleop = Teleop(env)
        corners = env.cloth.corner_positions()
        near = np.argsort(corners[:, 0])[:2]  # the two corners nearest the robot
        self.corner = int(near[rng.integers(2)])
        self.opposite = 3 - self.corner
        c = corners[self.corner]
        # the hand on the side of the opposite corner: it reaches across the near side, where both arms
        # reach, and lays the corner down on its own side, where it reaches furthest
        self.hand = 0 if corners[self.opposite, 1] < 0 else 1
        inward = corners[self.opposite, :2] - c[:2]
        inward /= np.linalg.norm(inward)
        self.point = c[:2] + inward * rng.uniform(0.006, 0.014) + rng.normal(0.0, 0.003, 2)
        if mistake == "miss":
            self.point = c[:2] - inward * 0.06
        self.yaw = math.atan2(inward[1], inward[0]) + math.pi / 2
        self.speed = rng.uniform(0.6, 1.0)
        self.wobble = rng.uniform(0.0, 0.004)
        self.arc = rng.uniform(0.85, 1.15)
        self.pause = int(rng.integers(0, 4))
        self.phase = "grab"
        self.level = 0
        self._steps = 0
        self.retries = 0  #: missed grasps recovered from
        self.aim = self.point  # where the grasp is aimed now (the misjudged point first, with retry)
        # drawn only with retry > 0, so the plain operator's random stream is unchanged
        if retry > 0 and mistake is None and rng.random() < retry:
            self.aim = c[:2] - inward * rng.uniform(0.035, 0.05)
        self.short = None  #: the share of the way a relayed corner is first laid at
        if relay > 0 and mistake is None and rng.random() < relay:
            self.short = float(rng.uniform(0.55, 0.8))
        self.mistake_span: tuple[int, int] | None = (0, 0) if self.aim is not self.point else None
        self._lifted = 0

    def reset(self) -> None:
        """Policies are reset after every env reset; an operator is made per episode (``env.expert()``)."""

    def resume(self) -> FoldOperator:
        """Take over an episode another demonstrator has driven so far, from the state it left (returns self).

        A folded cloth: only END is left (release, go home). A hand holding the cloth: the corner nearest
        it is carried on from where it is to the corner opposite it, by that hand (the hand is not opened
        to grasp again). Otherwise the operator starts with its grasp, as in a fresh episode, at a corner
        chosen from where the cloth now lies."""
        env = self.env
        if env.folded():
            self.phase = "end"
            return self
        for hand in range(2):
            if len(env.held_vertices(hand)):
                corners, tcp = env.cloth.corner_positions(), env.tcp(hand)
                self.corner = int(np.argmin(np.linalg.norm(corners[:, :2] - tcp[:2], axis=1)))
                self.opposite = 3 - self.corner
                inward = corners[self.opposite, :2] - corners[self.corner, :2]
                self.yaw = math.atan2(inward[1], inward[0]) + math.pi / 2
                self.hand, self.point = hand, tcp[:2].copy()
                self.aim = self.point
                t = self.teleop
                t.hand, t.yaw, t.setpoint, t.level = hand, self.yaw, tcp, MANUAL
                t.closed[hand] = True
                self.phase, self._wait = "carry", 0
                return self
        return self

    def _target(self) -> np.ndarray:
        c = self.env.cloth.corner_positions()
        goal = c[self.opposite, :2] + (c[self.corner, :2] - c[self.opposite, :2]) * 0.08
        if self.mistake == "short":
            start = self.point
            goal = start + (goal - start) * 0.5
        elif self.short is not None:
            goal = self.point + (goal - self.point) * self.short
        return goal

    def act(self, obs: Any = None) -> np.ndarray:
        del obs
        t, env = self.teleop, self.env
        self._steps += 1
        if self.phase == "grab":
            action, done = t.auto(self.aim, self.hand, self.yaw)
            if done and self.aim is not self.point and not env.holding(self.hand):
                # the cloth did not come up: open, and grasp again at the corner
                t.closed[self.hand] = False
                self.aim, self.retries = self.point, self.retries + 1
                self.mistake_span = (0, self._steps)
            elif done:
                self.phase, self._wait = "carry", self.pause
                if self.short is not None and self.mistake_span is None:
                    self.mistake_span = (self._steps, self._steps)  # the short carry starts; its end set at the re-grasp
        elif self.phase == "carry":
            if self._wait > 0:  # the operator takes over the mouse
                self._wait -= 1
                action = t.manual(np.zeros(3))
            else:
                # over the cloth in an arc: highest half way, low at both ends, so the part carried over never
                # pulls on the part that stays (a straight, high carry drags the cloth's side corners in)
                goal_xy = self._target()
                span = max(float(np.linalg.norm(goal_xy - self.point)), 1e-9)
                along = float(np.clip(np.dot(t.setpoint[:2] - self.point, goal_xy - self.point) / span**2, 0.0, 1.0))
                ahead = min(1.0, along + 0.08 * self.speed)
                xy = self.point + (goal_xy - self.point) * ahead + self.rng.normal(0.0, self.wobble, 2)
                z = SHEET_Z + 0.015 + ARC * self.arc * math.sin(math.pi * ahead)
                action = t.manual(np.array([*xy, z]) - t.setpoint)
                if self.mistake == "drop" and along > 0.5:
                    action = t.manual(np.zeros(3), close=False)
                    self.phase = "end"
                elif along > 0.97:
                    self.phase = "lay"
        elif self.phase == "lay":
            goal = np.array([*self._target(), SHEET_Z + 0.012])
            err = goal - t.setpoint
            action = t.manual(err * min(1.0, 0.015 / max(float(np.linalg.norm(err)), 1e-9)))
            if np.linalg.norm(env.tcp(t.hand) - goal) < 0.012 or err[2] > -0.002:
                self.phase, self._wait = ("stay" if self.mistake == "stay" else "release" if self.short is not None else "end"), 3
        elif self.phase == "release":  # a relayed corner laid short: let go and lift clear at the manual level
            self._lifted += 1
            up = np.array([0.0, 0.0, 0.02 if self._lifted > 3 else 0.0])
            action = t.manual(up, close=False)
            if t.setpoint[2] >= SHEET_Z + HOVER - 0.01:
                # grasp the corner again where it lies, from the same side, and carry it the rest of the way
                c = env.cloth.corner_positions()
                inward = c[self.opposite, :2] - c[self.corner, :2]
                inward /= max(float(np.linalg.norm(inward)), 1e-9)
                self.point = self.aim = c[self.corner, :2] + inward * self.rng.uniform(0.006, 0.014)
                self.short, self.phase, self.retries = None, "grab", self.retries + 1
                self.mistake_span = (self.mistake_span[0], self._steps)
        elif self.phase == "stay":  # lets go, and rests there
            action = t.manual(np.zeros(3), close=False)
        else:
            action, _ = t.end()
        self.level = t.level
        if self.noise > 0:
            action = np.clip(action + self.rng.normal(0.0, self.noise, action.shape), -1.0, 1.0).astype(np.float32)
        return action

    @property
    def level_name(self) -> str:
        return LEVELS[self.level]


ClothFoldEnv.Expert = FoldOperator

__all__ = ["ClothFoldEnv", "FoldOperator", "MISTAKES", "MANUAL", "END"]
