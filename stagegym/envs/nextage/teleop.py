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
PINCH_Z = 0.007  #: fingertip centre height over the sheet when closing: the round tips sweep the cloth's vertices, m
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
