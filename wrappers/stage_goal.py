"""One stage of a task as a goal of its own: for learning a stage with plain RL (the examples' PPO runs).

Whole multi-stage tasks are out of reach of RL from scratch on a CPU budget (``benchmarks/rl_pushball``:
PPO and SAC reach 0 % success on Push a Ball in 25 minutes), but a single stage is a short-horizon
problem. :class:`StageGoal` ends the episode when stage ``stage`` is completed and pays the change of that
stage's own shaping progress (:meth:`~stagegym.envs.base.StageEnv.stage_shaping`, the term of the env's
potential, 0..1) plus ``bonus`` on completion: potential-based up to the bonus, so it cannot make lingering
pay. ``info["goal_reached"]`` says whether the stage was completed; the env's reward stays in
``info["env_reward"]`` as for every reward wrapper.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class StageGoal(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """End an episode when stage ``stage`` is done; reward its shaping progress (see the module docstring).

    Args:
        env: a stagegym env (any obs mode).
        stage: index of the stage to learn (``env.unwrapped.task.stages``); earlier stages must already
            be done at reset for it to make sense, which holds for stage 0 of every task.
        bonus: reward on the step the stage is completed.
        scale: factor on the shaping term (1: the stage's progress from 0 to 1 pays 1 in all).
    """

    def __init__(self, env: gym.Env, stage: int = 0, bonus: float = 1.0, scale: float = 1.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, stage=stage, bonus=bonus, scale=scale)
        gym.Wrapper.__init__(self, env)
        task = env.unwrapped.task
        if not 0 <= int(stage) < task.num_stages:
            names = ", ".join(f"{i} {s.name}" for i, s in enumerate(task.stages))
            raise ValueError(f"{task.env_id} has stages {names}; stage={stage} is not one of them.")
        self.stage, self.bonus, self.scale = int(stage), float(bonus), float(scale)
        self._progress = 0.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._progress = self.env.unwrapped.stage_shaping(self.stage)
        info["goal_reached"] = bool(np.asarray(info["stages_done"])[self.stage])
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        reached = bool(np.asarray(info["stages_done"])[self.stage])
        progress = 1.0 if reached else self.env.unwrapped.stage_shaping(self.stage)
        reward = self.scale * (progress - self._progress) + (self.bonus if info["stage_completed"] == self.stage else 0.0)
        self._progress = progress
        info["env_reward"] = env_reward
        info["goal_reached"] = reached
        return obs, float(reward), bool(terminated or reached), bool(truncated), info


__all__ = ["StageGoal"]
