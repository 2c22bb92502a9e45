"""BODA's stage-wise planning loop (section III.B), independent of the planner: stage classifiers, the
stage judge, and the bookkeeping that says which stage's reward to plan on."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import gymnasium as gym

from stagegym.baselines.planning.config import StageLoopConfig
from stagegym.envs.base import StageEnv


class StageReward(Protocol):
    """A stage classifier: how well stage ``stage`` is achieved in the env's current state, in [0, 1].

    Called on the planner's scratch env (after every candidate step) and on the real env (for the
    threshold test). ``obs`` is the observation of that state when the object has a true
    ``needs_obs`` attribute (built only then), else None.
    """

    def __call__(self, env: StageEnv, stage: int, obs: Any | None) -> float: ...


#: the stage judge: is stage ``stage`` completed? ``(real env, its current observation, stage)``
Judge = Callable[[gym.Env, Any, int], bool]


class OracleStageReward:
    """The env's ground truth restricted to one stage, as a stage classifier in [0, 1]: 1 if the
    stage's physical predicate holds now, else ``progress_weight`` times the stage's shaping
    progress (the term of the dense potential, clipped to [0, 0.999]).

    Unlike ``info["stage"]`` it is not latched: an earlier stage that is physically undone scores
    below 1 again, which is what the reset behaviour plans towards. ``progress_weight < 1`` keeps
    a clear gap between "almost" and "done": the env's potential rises by as little as 0.001 on
    completing a stage (Push a Ball's retract: the tool height is maxed out before the predicate,
    which also wants the ball still on the target, holds), too little for a summed score to prefer
    a slower candidate that completes over a faster one that knocks the ball away.
    """

    needs_obs = False

    def __init__(self, progress_weight: float = 0.5) -> None:
        if not 0.0 <= progress_weight <= 1.0:
            raise ValueError(f"progress_weight must be in [0, 1]; got {progress_weight}.")
        self.progress_weight = float(progress_weight)

    def __call__(self, env: StageEnv, stage: int, obs: Any | None = None) -> float:
        del obs
        if env.stage_holds(stage):
            return 1.0
        return self.progress_weight * env.stage_shaping(stage)


#: the default stage classifier of the stage-wise loop
oracle_stage_reward = OracleStageReward()


def oracle_judge(env: gym.Env, obs: Any, stage: int) -> bool:
    """Ground-truth judge: the env's own (latched, in-order) stage record, ``info["stage"] > stage``."""
    del obs
    return int(env.unwrapped.stage) > stage


@dataclass
class StageEvent:
    """One decision of the stage-wise loop: at real step ``step``, ``kind`` in ``judge_ok``,
    ``judge_fail``, ``timeout`` (threshold not met within ``patience``), ``reset_done``,
    ``undone`` (the judge says the previous stage is no longer done), ``finished``."""

    step: int
    kind: str
    stage: int
    score: float


class StageLoop:
    """The bookkeeping of BODA's stage-wise planning, independent of the planner.

    ``update`` is called before each replan with the real env; it returns the index of the stage
    whose reward the planner must use now: the current stage (``mode == "advance"``), or the
    previous one during a reset (``mode == "reset"``).
    """

    def __init__(
        self,
        num_stages: int,
        config: StageLoopConfig,
        stage_reward: StageReward,
        judge: Judge,
    ) -> None:
        config.validate()
        self.num_stages = num_stages
        self.config = config
        self.stage_reward = stage_reward
        self.judge = judge
        self.reset()

    def reset(self) -> None:
        self.stage = 0
        self.mode: Literal["advance", "reset"] = "advance"
        self.replans = 0
        self.events: list[StageEvent] = []
        #: (real step, stage the reward belongs to, mode) of every replan
        self.history: list[tuple[int, int, str]] = []

    @property
    def done(self) -> bool:
        return self.stage >= self.num_stages

    @property
    def reward_stage(self) -> int:
        if self.done:
            return self.num_stages - 1
        return self.stage - 1 if self.mode == "reset" else self.stage

    def _score(self, env: StageEnv, stage: int, obs: Any) -> float:
        return float(self.stage_reward(env, stage, obs if getattr(self.stage_reward, "needs_obs", False) else None))

    def update(self, real_env: gym.Env, score_env: StageEnv, obs: Any, step: int) -> int:
        """Advance the loop on the real state; ``score_env`` holds that same state (the stage
        reward may be evaluated on it without touching the real env)."""
        cfg = self.config
        if cfg.recheck_previous and 0 < self.stage < self.num_stages:
            if not self.judge(real_env, obs, self.stage - 1):
                # the previous stage is no longer done: go back and redo it
                self.stage -= 1
                self.mode, self.replans = "advance", 0
                self.events.append(StageEvent(step, "undone", self.stage, float("nan")))
        if self.mode == "reset":
            prev = self._score(score_env, self.stage - 1, obs)
            if prev >= cfg.alpha or self.replans >= cfg.reset_replans:
                self.events.append(StageEvent(step, "reset_done", self.stage - 1, prev))
                self.mode, self.replans = "advance", 0
        while self.mode == "advance" and not self.done:
            score = self._score(score_env, self.stage, obs)
            if score >= cfg.alpha:
                if self.judge(real_env, obs, self.stage):
                    self.events.append(StageEvent(step, "judge_ok", self.stage, score))
                    self.stage += 1
                    self.replans = 0
                    if self.done:
                        self.events.append(StageEvent(step, "finished", self.stage, score))
                    continue
                self.events.append(StageEvent(step, "judge_fail", self.stage, score))
                self._start_reset()
            elif self.replans >= cfg.patience:
                self.events.append(StageEvent(step, "timeout", self.stage, score))
                self._start_reset()
            break
        self.replans += 1
        self.history.append((step, self.reward_stage, self.mode))
        return self.reward_stage

    def _start_reset(self) -> None:
        self.replans = 0
        # stage 0 has no previous stage to reset to: try it again from where the robot is
        self.mode = "reset" if self.stage > 0 else "advance"
