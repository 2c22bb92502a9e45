"""Teleoperation of the Nextage at the paper's three command levels, and a scripted operator.

The levels (the cloth-folding paper, Fig. 6):

* **automatic** (:data:`AUTO`): the operator picks a grasp point on the table; the robot moves there,
  descends, closes the hand and lifts by itself;
* **manual** (:data:`MANUAL`): the operator drives the holding hand's fingertip centre (the paper uses a 3D
  mouse; here the keyboard or a gamepad, or a script), and opens or closes it;
* **END** (:data:`END`): the robot releases, lifts clear and returns to the home pose, where the sequence
  ends, so that it can repeat.

:class:`Teleop` turns commands at these levels into env actions through the arm IK
(:meth:`~stagegym.envs.nextage.robot.NextageEnv.ik_targets`); :class:`ScriptedOperator` issues them the way
a person does (a grasp point picked by eye, an uneven hand, pauses), for unattended demonstration
collection, and is the Cloth Fold task's scripted expert. ``stagegym teleop`` drives :class:`Teleop` from
the keyboard (:func:`keyboard_session`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from stagegym.envs.nextage.cloth import SHEET_Z
from stagegym.envs.nextage.robot import HOME, MAX_DELTA

AUTO, MANUAL, END = 0, 1, 2
LEVELS: tuple[str, ...] = ("automatic", "manual", "end")
HOVER = 0.07  #: height above the sheet a hand travels at, m
PINCH_Z = 0.004  #: fingertip centre height over the sheet when closing: the round tips sweep in at the cloth's level, m
CLEAR = 0.12  #: height over the sheet a hand leaving the cloth rises to, m
MANUAL_STEP = 0.02  #: the largest fingertip move of one manual command, m per step (0.2 m/s)


class Teleop:
    """Command-level control of a :class:`~stagegym.envs.nextage.robot.NextageEnv` (its ``unwrapped`` env).

    Call one of :meth:`auto`, :meth:`manual`, :meth:`end` per control step; each returns the env action for
    this step. :attr:`level` is the level of the last command (what a demonstration records).
    """

    def __init__(self, env: Any) -> None:
        self.env = env
        self.level = AUTO
        self.hand = 0
        self.yaw = math.pi / 2
        self.setpoint = env.tcp(0)
        self.closed = np.zeros(2, dtype=bool)
        self._phase = 0
        self._wait = 0

    # ---------------------------------------------------------------- levels
    def auto(self, point: np.ndarray, hand: int, yaw: float, lift: float = HOVER) -> tuple[np.ndarray, bool]:
        """Grasp at ``point`` (x, y on the table) with ``hand``, fingers closing along ``yaw``: hover over it,
        descend, close, lift. Returns the action and whether the grasp motion has finished."""
        env, self.level = self.env, AUTO
        if self.hand != hand or self._phase == 0:
            self.hand, self.yaw, self._phase, self._wait = hand, float(yaw), 1, 0
        over = np.array([point[0], point[1], SHEET_Z + HOVER])
        down = np.array([point[0], point[1], SHEET_Z + PINCH_Z])
        tcp = env.tcp(hand)
        if self._phase == 1:  # travel to the hover point
            goal = over
            if np.linalg.norm(tcp - over) < 0.012:
                self._phase, self._wait = 2, 0
        elif self._phase == 2:  # descend until the fingertips are down (or stop on the table)
            goal = down
            self._wait += 1
            if (abs(tcp[2] - down[2]) < 0.006 and np.linalg.norm(tcp[:2] - down[:2]) < 0.01) or self._wait > 15:
                self._phase, self._wait = 3, 0
        elif self._phase == 3:  # close and let the fingers settle
            goal = down
            self.closed[hand] = True
            self._wait += 1
            if self._wait >= 4:
                self._phase = 4
        else:  # lift
            goal = np.array([point[0], point[1], SHEET_Z + lift])
            if tcp[2] >= SHEET_Z + lift - 0.01:
                self.setpoint = tcp
                self._phase = 0
                return self._act(goal), True
        return self._act(goal), False

    def manual(self, delta: np.ndarray, close: bool | None = None) -> np.ndarray:
        """Move the holding hand's fingertip setpoint by ``delta`` (m; at most 2 cm per step) and open or close it."""
        self.level = MANUAL
        step = np.asarray(delta, dtype=np.float64)
        norm = float(np.linalg.norm(step))
        if norm > MANUAL_STEP:
            step = step * (MANUAL_STEP / norm)
        self.setpoint = self.setpoint + step
        self.setpoint[2] = max(self.setpoint[2], SHEET_Z + PINCH_Z)
        if close is not None:
            self.closed[self.hand] = bool(close)
        return self._act(self.setpoint)

    def end(self) -> tuple[np.ndarray, bool]:
        """Release, lift clear, move back over the home position and settle in the home pose. Returns the
        action and whether the robot is home."""
        env = self.env
        if self.level != END:
            self.level, self._phase, self._wait = END, 1, 0
            self.setpoint = env.tcp(self.hand)
        self.closed[:] = False
        self._wait += 1
        if self._phase == 1:  # open, then lift straight up, clear of the cloth
            if self._wait > 3:
                self.setpoint[2] = SHEET_Z + CLEAR
            if self._wait > 3 and env.tcp(self.hand)[2] > SHEET_Z + CLEAR - 0.015:
                self._phase, self._wait = 2, 0
            return self._act(self.setpoint), False
        if self._phase == 2:  # back over the home position at that height
            goal = env.home_tcp(self.hand)
            goal[2] = max(goal[2], SHEET_Z + CLEAR)
            if np.linalg.norm(env.tcp(self.hand)[:2] - goal[:2]) < 0.02 or self._wait > 40:
                self._phase = 3
            return self._act(goal), False
        # joint space into the home pose, at most 0.6 of a full step per joint
        targets = env.arm_targets()
        delta = np.clip(HOME - targets, -MAX_DELTA * 0.6, MAX_DELTA * 0.6)
        action = env.action_for(targets + delta, self._grip())
        home = float(np.max(np.abs(env.motor_signals()[:12] - HOME))) < 0.05
        return action, home

    # ---------------------------------------------------------------- internals
    def _grip(self) -> np.ndarray:
        return np.where(self.closed, 1.0, -1.0)

    def _act(self, goal: np.ndarray) -> np.ndarray:
        env = self.env
        tcp = env.tcp(self.hand)
        err = goal - tcp
        norm = float(np.linalg.norm(err))
        # approach a far goal at a steady speed; the IK's own step ends the last centimetres
        aim = tcp + err * min(1.0, 0.035 / norm) if norm > 1e-9 else goal
        targets = env.ik_targets(self.hand, aim, self.yaw)
        return env.action_for(targets, self._grip())


# ---------------------------------------------------------------------- the keyboard (a person at the robot)
#: manual-level keys: each held key moves the fingertips this way (world axes; the robot faces +x)
KEYS: dict[str, tuple[float, float, float]] = {
    "up": (1, 0, 0), "down": (-1, 0, 0), "left": (0, 1, 0), "right": (0, -1, 0), "r": (0, 0, 1), "f": (0, 0, -1),
    "w": (1, 0, 0), "s": (-1, 0, 0), "a": (0, 1, 0), "d": (0, -1, 0),
}
HELP = ("click the top view: grasp there (automatic) | arrows or WASD: move the hand, R/F: up/down, "
        "SPACE: open/close (manual) | ENTER: END (release, go home) | ESC: stop (finished episodes are kept)")


def manual_command(pressed: set[str], speed: float = MANUAL_STEP) -> np.ndarray:
    """The fingertip move (m) of one manual step for the keys held down (names as pygame's ``key.name``)."""
    move = np.zeros(3)
    for key in pressed:
        move += KEYS.get(key, (0.0, 0.0, 0.0))
    norm = float(np.linalg.norm(move))
    return move * (speed / norm) if norm > 0 else move


def top_view_point(env: Any, u: float, v: float) -> np.ndarray:
    """The table point (x, y) under pixel ``(u, v)`` (fractions of the width and height, from the top left) of
    the orthographic ``top`` camera."""
    m, d = env.model, env.data
    cam = m.camera("top").id
    extent = float(m.cam_fovy[cam])  # an orthographic camera's fovy is its height in metres
    rot = d.cam_xmat[cam].reshape(3, 3)
    p = d.cam_xpos[cam] + rot[:, 0] * (u - 0.5) * extent + rot[:, 1] * (0.5 - v) * extent
    return p[:2].copy()


class Aborted(Exception):
    """The person at the keyboard stopped the session (ESC, or closed the window)."""


class KeyboardOperator:
    """A person teleoperating through a pygame window (``stagegym teleop``): the head camera's view (the
    paper's first-person display) beside the top view, the three command levels on the keys of :data:`HELP`.

    Acts like a scripted expert (``act(obs)``, :attr:`level`), so its episodes are recorded by the same
    recorder as the scripted operator's. Needs pygame (``pip install stagegym[teleop]``) and a display.
    """

    def __init__(self, env: Any, size: int = 336) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise RuntimeError("keyboard teleoperation needs pygame: pip install 'stagegym[teleop]' (or use --scripted).") from exc
        from stagegym.sim.render import CameraRenderer

        self.pg, self.env, self.size = pygame, env, size
        pygame.init()
        try:
            self.screen = pygame.display.set_mode((2 * size, size))
        except pygame.error as exc:  # pragma: no cover - depends on the machine
            raise RuntimeError(f"no display for the teleoperation window ({exc}); use --scripted on a headless machine.") from exc
        pygame.display.set_caption("stagegym teleop: " + HELP)
        self.views = [CameraRenderer(env.model, cam, size, size, fast=True) for cam in ("head", "top")]
        self.teleop = Teleop(env)
        self.level, self.point, self.closed = AUTO, None, False

    def reset(self) -> None:
        """Nothing to forget: the operator is made per episode."""

    def act(self, obs: Any = None) -> np.ndarray:
        del obs
        pg, t, env = self.pg, self.teleop, self.env
        for event in pg.event.get():
            if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                raise Aborted
            if event.type == pg.MOUSEBUTTONDOWN and self.point is None and event.pos[0] >= self.size:
                self.point = top_view_point(env, (event.pos[0] - self.size) / self.size, event.pos[1] / self.size)
            if event.type == pg.KEYDOWN and event.key == pg.K_SPACE:
                self.closed = not self.closed
            if event.type == pg.KEYDOWN and event.key == pg.K_RETURN:
                self.level = END
        held = pg.key.get_pressed()
        pressed = {name for name in KEYS if held[pg.key.key_code(name)]}
        if self.level == END:
            action, _ = t.end()
        elif self.point is not None and self.level == AUTO:
            hand = 0 if self.point[1] < 0 else 1
            action, done = t.auto(self.point, hand, math.pi / 2)
            if done:
                self.level, self.closed = MANUAL, True
        elif self.level == MANUAL:
            action = t.manual(manual_command(pressed), close=self.closed)
        else:  # waiting for the grasp point
            action = t.manual(np.zeros(3))
        self._draw()
        return action

    def _draw(self) -> None:
        pg = self.pg
        for k, view in enumerate(self.views):
            image = view.rgb(self.env.data)
            self.screen.blit(pg.surfarray.make_surface(image.swapaxes(0, 1)), (k * self.size, 0))
        pg.display.flip()

    def close(self) -> None:
        for view in self.views:
            view.close()
        self.pg.quit()
