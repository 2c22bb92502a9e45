"""Scripted experts for the ABB desk tasks: closed-loop waypoint sequences in tool space.

An expert is a list of phases. Each phase names a tool target (position, yaw, grip), computed
from the current state so the script follows the objects, and a condition that ends it. The
expert turns the target into an ``ee`` action, optionally adds Gaussian noise, and advances when
the condition holds. Experts read the simulator directly (they are oracles that produce
demonstrations); they never change it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from stagegym.envs.abb.base import wrap_angle
from stagegym.envs.experts import expert_args

if TYPE_CHECKING:
    from stagegym.envs.abb.base import AbbDeskEnv

OPEN, CLOSED = -1.0, 1.0


@dataclass
class Phase:
    """One leg of a script.

    ``target`` returns ``(position, yaw, grip)``. The phase ends after at least ``min_steps`` steps
    once the tool is within ``tol`` of the target (``tol=None``: time alone) and ``until`` (if any)
    holds, or after ``max_steps`` regardless. ``speed`` scales the approach (1 = full speed).
    """

    name: str
    target: Callable[[], tuple[np.ndarray, float, float]]
    tol: float | None = 0.006
    min_steps: int = 0
    max_steps: int = 60
    until: Callable[[], bool] | None = None
    speed: float = 1.0


class ScriptedExpert(ABC):
    """Base class of the task experts: ``act(obs) -> action`` for ``control="ee"``.

    Args:
        env: the unwrapped task env.
        noise: standard deviation of Gaussian noise added to each action (then clipped).
        mistake: ``None`` for a correct demonstration, or one of the task's ``MISTAKES``.
        seed: seed of the noise generator (None: drawn from the env's generator, so a seeded
            ``reset`` also fixes the expert's noise).
    """

    MISTAKES: dict[str, str] = {}
    #: index of the stage each mistake makes fail
    MISTAKE_STAGE: dict[str, int] = {}

    def __init__(self, env: AbbDeskEnv, noise: float = 0.0, mistake: str | None = None, seed: int | None = None) -> None:
        if env.control != "ee":
            raise ValueError(
                f"{env.task.env_id}: the scripted expert drives the tool; make the env with control='ee' "
                f"(got control={env.control!r})."
            )
        self.noise, self.rng = expert_args(env, noise, mistake, self.MISTAKES, seed)
        self.env = env
        self.mistake = mistake
        self.phases = self.build_phases()
        self.index = 0
        self.steps_in_phase = 0

    @property
    def target_stage(self) -> int | None:
        """The stage this expert's mistake makes fail (None for a correct expert)."""
        return None if self.mistake is None else self.MISTAKE_STAGE[self.mistake]

    @property
    def phase(self) -> str:
        return self.phases[min(self.index, len(self.phases) - 1)].name

    @property
    def done(self) -> bool:
        return self.index >= len(self.phases)

    @abstractmethod
    def build_phases(self) -> list[Phase]:
        """The task's script."""

    def act(self, obs=None) -> np.ndarray:
        del obs  # the expert is an oracle and reads the simulator
        arm = self.env.arm
        while True:
            phase = self.phases[min(self.index, len(self.phases) - 1)]
            pos, yaw, grip = phase.target()
            err = float(np.linalg.norm(pos - arm.tcp_pos()))
            if self.done:
                break
            reached = phase.tol is None or err < phase.tol
            ok = reached and (phase.until is None or phase.until())
            if (self.steps_in_phase >= phase.min_steps and ok) or self.steps_in_phase >= phase.max_steps:
                self.index += 1
                self.steps_in_phase = 0
                continue
            break
        self.steps_in_phase += 1
        action = np.zeros(5)
        # move the controller's tool target straight to the waypoint, at most one full step
        action[:3] = np.clip((pos - arm.target_pos) / arm.pos_step, -phase.speed, phase.speed)
        action[3] = np.clip(wrap_angle(yaw - arm.target_yaw) / arm.yaw_step, -1.0, 1.0)
        action[4] = grip
        if self.noise > 0:
            action[:4] += self.rng.normal(0.0, self.noise, size=4)
        return np.clip(action, -1.0, 1.0).astype(np.float32)
