"""Template: a new task in ~60 lines. Copy this file, rename the class and the task, and fill in the hooks.

Reach a marker, then raise the tool: two stages on the ABB desk arm (the family base gives the robot,
controller, observations, cameras and guards). To ship a task, declare it in your pyproject::

    [project.entry-points."stagegym.envs"]
    MyTask = "my_package.my_task:MyTaskEnv"

The test suite for every registered env (check_env, seeded determinism, pickling, expert, mistakes)
runs on this template too (tests/conftest.py registers it as ``stagegym/TemplateReach-v0``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from stagegym.envs.abb.base import AbbDeskEnv, add_target_marker, desk_task
from stagegym.envs.abb.expert import CLOSED, Phase, ScriptedExpert
from stagegym.spec import Stage

REACH_TOL, RAISE_Z = 0.02, 0.15


class TemplateReachEnv(AbbDeskEnv):
    """Reach the green marker (stage 0), then raise the tool 15 cm above the desk (stage 1).

    State observation: the 25 arm terms, then the marker position (3).
    """

    task = desk_task(
        "TemplateReach",
        (Stage("reach", "tool within 2 cm of the marker"), Stage("raise", "tool at least 15 cm above the desk after the reach")),
        max_episode_steps=80,
    )
    task_obs_dim = 3

    def _add_props(self, spec: mujoco.MjSpec) -> None:
        add_target_marker(spec, "goal", [((0.0, 0.0, 0.0), (0.01, 0.01, 0.01))], rgba=(0.15, 0.7, 0.3, 0.8))

    def _bind_task(self) -> None:
        self._goal = self.model.body("goal").mocapid[0]

    def _reset_task(self, rng: np.random.Generator) -> None:
        self.data.mocap_pos[self._goal] = [rng.uniform(0.3, 0.4), rng.uniform(-0.1, 0.1), rng.uniform(0.04, 0.08)]

    def goal(self) -> np.ndarray:
        return self.data.mocap_pos[self._goal].copy()

    def _task_obs(self) -> np.ndarray:
        return self.goal()

    def _stage_predicate(self, stage: int) -> bool:
        tool = self.arm.tcp_pos()
        return bool(np.linalg.norm(tool - self.goal()) < REACH_TOL) if stage == 0 else bool(tool[2] >= RAISE_Z)

    def _stage_progress(self, stage: int) -> float:
        tool = self.arm.tcp_pos()
        if stage == 0:
            return float(np.exp(-np.linalg.norm(tool - self.goal()) / 0.1))
        return float(np.clip((tool[2] - self.goal()[2]) / (RAISE_Z - self.goal()[2]), 0.0, 1.0))

    class Expert(ScriptedExpert):
        """Go to the marker and up; the mistake ``stop_short`` halts 5 cm before the marker (fails ``reach``)."""

        MISTAKES = {"stop_short": "stops 5 cm short of the marker, then raises"}
        MISTAKE_STAGE = {"stop_short": 0}

        def build_phases(self) -> list[Phase]:
            env = self.env
            short = np.array([0.0, 0.0, 0.05]) if self.mistake == "stop_short" else np.zeros(3)
            return [
                Phase("reach", lambda: (env.goal() + short, 0.0, CLOSED), tol=0.008, max_steps=50),
                Phase("raise", lambda: (env.goal() * [1, 1, 0] + [0, 0, RAISE_Z + 0.02], 0.0, CLOSED), tol=0.01, max_steps=40),
            ]
