"""Model-predictive control with the cross-entropy method (CEM), the simulator itself as the model.

Why a simulator-model planner: it is the upper reference for the learned-model planner of the
BODA paper (``baselines/latent.py``): with a perfect model, how far does CEM planning on a
given reward get? It answers whether a reward (the env's own, or a learned one) can be planned
on at all, independently of how well a latent model was learned.

How it plans (:class:`CEMPlanner`):

* The planner keeps a private *scratch* copy of the env (same class and constructor kwargs, read
  from gymnasium's ``EzPickle`` record; ``render_mode`` dropped). Every candidate rollout starts
  with ``scratch.set_state(root)`` where ``root`` is the real env's ``get_state()``, so planning
  never touches the real env, and the rollouts are exact: ``set_state`` restores everything that
  determines the future, bit for bit.
* CEM over open-loop action sequences ``(horizon, action_dim)``: sample a population around a
  mean with per-step std (optionally AR(1)-correlated in time, so sustained motions such as
  closing the jaws are likelier), score them, refit mean and std to the elites (smoothed by
  ``momentum``), for ``iterations`` rounds. The best elites of a round are kept in the next
  round's pool (as in iCEM), so the best score can only grow. The best sequence found (or the
  mean) is executed for ``replan_every`` steps, then the plan is shifted by that much
  (warm start) and planning starts again from the new real state.
* Scoring reward (``CEMConfig.reward``): ``"auto"`` reads the run's reward from the env's wrapper
  chain (an :class:`~stagegym.wrappers.base.EnvReward` plugin gives ``sparse``/``dense``, a
  :class:`~stagegym.wrappers.base.LearnedReward` gives its reward model, scored in one batch per
  CEM round), else the env's own ``reward_type``; ``"env"``: the scratch env's own ``reward_type``;
  ``"dense"``/``"sparse"``; or a callable ``reward(obs, info) -> float``.
  ``scoring="sum"`` sums (discounted) per-step rewards, ``"terminal"`` scores only the last state
  of each candidate, so observation frames are built (rendered, for pixel envs) only there.
* Lean stepping (``lean=True``, default): the candidate steps call the env's own lower-level hooks
  (``_apply_action``, ``_simulate``, divergence check, ``_after_physics``, the stage predicate,
  ``_compute_potential``), i.e. :meth:`StageEnv.step` minus action validation, observation
  building and the info dict, which the state rewards do not need. It is exact: a test checks
  that states and rewards match ``env.step`` bit for bit, so it notices if ``StageEnv.step``
  changes. Observations and info are built only when the reward needs them. ``lean=False``
  steps the scratch env through its public ``step`` (slower; use it for an env subclass whose
  ``step`` does more than the base class).

Why not ``mujoco.rollout``: the controller (damped-least-squares IK on the current Jacobian) runs
in Python on every control step, so the physics can not be rolled out open-loop in C over a whole
horizon; the candidates are stepped one after another on one scratch ``MjData``.

The stage-wise loop of BODA (``stagewise=True``, :class:`StageLoop`): plan against the current
stage's reward (a "stage classifier" in [0, 1]; by default the oracle :class:`OracleStageReward`,
the env's ground-truth predicate and shaping progress of that stage), and once its score on the real state
reaches the threshold ``alpha``, ask the stage judge (default :func:`oracle_judge`, the env's
``info["stage"]``; BODA plugs in here) and advance, or switch to the previous stage's reward to
reset. A stage that does not reach the threshold within ``patience`` replans also triggers that
reset. Every decision is recorded in :attr:`StageLoop.events`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Protocol

import gymnasium as gym
import numpy as np

from stagegym.baselines.base import Agent, Budget, EnvFactory, Policy
from stagegym.envs.base import StageEnv
from stagegym.wrappers.base import EnvReward, LearnedReward, RewardModel

RewardName = Literal["auto", "env", "dense", "sparse"]
#: a reward on one (observation, info) pair, as the scratch env reports them after a step
RewardFn = Callable[[Any, dict[str, Any]], float]
#: the score a diverged candidate gets: below any real score, so it is chosen only if all diverge
UNSTABLE_SCORE = -1e6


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
        if env._stage_predicate(stage):
            return 1.0
        return self.progress_weight * min(max(float(env._stage_progress(stage)), 0.0), 0.999)


#: the default stage classifier of the stage-wise loop
oracle_stage_reward = OracleStageReward()


def oracle_judge(env: gym.Env, obs: Any, stage: int) -> bool:
    """Ground-truth judge: the env's own (latched, in-order) stage record, ``info["stage"] > stage``."""
    del obs
    return int(env.unwrapped.stage) > stage


# ====================================================================== configuration
@dataclass
class StageLoopConfig:
    """Settings of the stage-wise loop (BODA section III.B).

    Attributes:
        alpha: classifier threshold in [0, 1]: the judge is asked once the current stage's score on
            the real state reaches it. With the oracle stage reward 1.0 means "the physical predicate
            holds"; 0.999 is the largest shaping value, so any ``alpha`` in (0.999, 1] means the same.
        patience: replans on a stage without reaching ``alpha`` before switching to the previous
            stage's reward to reset (the paper's "if the threshold is not met").
        reset_replans: replans spent on the previous stage's reward in a reset; the reset also ends
            as soon as that reward reaches ``alpha``.
        recheck_previous: at every replan, ask the judge whether the previous stage is still done,
            and go back to it if not (an undone stage, e.g. the state was restored externally).
            Cheap with the oracle; switch off for an expensive judge.
    """

    alpha: float = 1.0
    patience: int = 30
    reset_replans: int = 3
    recheck_previous: bool = True

    def validate(self) -> None:
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"StageLoopConfig.alpha must be in [0, 1] (a classifier threshold); got {self.alpha}.")
        if self.patience < 1:
            raise ValueError(f"StageLoopConfig.patience must be >= 1 replan; got {self.patience}.")
        if self.reset_replans < 1:
            raise ValueError(f"StageLoopConfig.reset_replans must be >= 1 replan; got {self.reset_replans}.")


@dataclass
class CEMConfig:
    """Settings of :class:`CEMPlanner`.

    Attributes:
        population: candidate action sequences per CEM round.
        elites: best candidates the mean and std are refitted to (< population).
        iterations: CEM rounds per planning step (the Budget's ``planner_iterations`` overrides it
            in :class:`CEMAgent`).
        horizon: planned steps per candidate.
        replan_every: steps of the plan executed before planning again (1 = replan every step).
        init_std: sampling std at the start of every planning step, in action units ([-1, 1]).
        min_std: floor of the refitted std, so the search never collapses completely.
        momentum: weight of the previous mean/std in each refit (0 = the elites' statistics alone).
        keep_elites: best candidates of a round carried into the next round's pool (not rescored).
        noise_correlation: AR(1) coefficient of the sampling noise along time, in [0, 1): 0 is white
            noise; higher values sample smoother, sustained motions.
        warm_start: start each planning step from the previous plan shifted by ``replan_every``;
            else from zeros.
        warm_pad: what fills the end of a shifted plan. ``"hold"``: the action that holds the
            current command: zero for the relative dimensions (tool or joint deltas) and the last
            value for the absolute ones (``hold_dims``, e.g. the grip); ``"zero"``: zeros;
            ``"repeat"``: the last action. Repeating motion deltas drifts the arm steadily away
            where the reward is flat; zeroing the grip half-opens the jaws.
        hold_dims: the absolute action dimensions for ``warm_pad="hold"``; None: the env's grip
            (the last dimension of the ABB arm's ``ee`` and ``joint`` actions), none for other envs.
        execute: ``"best"``: the best sequence found (its score is exactly what the real env gets,
            the model being the simulator); ``"mean"``: the final CEM mean.
        reward: scoring reward: ``"auto"``, ``"env"``, ``"dense"``, ``"sparse"`` or a callable
            ``(obs, info) -> float`` (see the module docstring). Ignored by the stage-wise loop,
            which scores with the stage reward.
        scoring: ``"sum"`` of discounted per-step rewards, or ``"terminal"``: only the last state
            of each candidate is scored (and only its observation built).
        discount: per-step discount of ``"sum"`` scoring.
        lean: step candidates through the env's lower-level hooks (exact, faster) instead of ``step``.
        seed: seed of the sampling generator (a planner's actions are a function of it and the env).
        stagewise: run the stage-wise loop (:class:`StageLoop`) with ``stage_loop`` settings.
        stage_loop: settings of the stage-wise loop.
        scratch_kwargs: constructor kwargs overriding the real env's for the scratch env (e.g.
            ``{"obs_mode": "pixels"}`` for a pixel reward while acting on states).
    """

    population: int = 32
    elites: int = 6
    iterations: int = 3
    horizon: int = 15
    replan_every: int = 3
    init_std: float = 0.5
    min_std: float = 0.05
    momentum: float = 0.1
    keep_elites: int = 2
    noise_correlation: float = 0.5
    warm_start: bool = True
    warm_pad: Literal["hold", "zero", "repeat"] = "hold"
    hold_dims: tuple[int, ...] | None = None
    execute: Literal["best", "mean"] = "best"
    reward: RewardName | RewardFn = "auto"
    scoring: Literal["sum", "terminal"] = "sum"
    discount: float = 1.0
    lean: bool = True
    seed: int = 0
    stagewise: bool = False
    stage_loop: StageLoopConfig = field(default_factory=StageLoopConfig)
    scratch_kwargs: dict[str, Any] | None = None

    def validate(self) -> None:
        """Raise ValueError naming the bad field (called by the planner before anything runs)."""
        for name in ("population", "elites", "iterations", "horizon", "replan_every"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"CEMConfig.{name} must be a positive integer; got {value!r}.")
        if self.elites >= self.population:
            raise ValueError(f"CEMConfig.elites ({self.elites}) must be smaller than population ({self.population}).")
        if not 0 <= self.keep_elites <= self.elites:
            raise ValueError(f"CEMConfig.keep_elites must be in [0, elites={self.elites}]; got {self.keep_elites}.")
        if self.replan_every > self.horizon:
            raise ValueError(f"CEMConfig.replan_every ({self.replan_every}) must not exceed horizon ({self.horizon}).")
        if not self.init_std > 0 or not 0 <= self.min_std <= self.init_std:
            raise ValueError(
                f"CEMConfig needs init_std > 0 and 0 <= min_std <= init_std; got {self.init_std}, {self.min_std}."
            )
        if not 0.0 <= self.momentum < 1.0:
            raise ValueError(f"CEMConfig.momentum must be in [0, 1); got {self.momentum}.")
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ValueError(f"CEMConfig.noise_correlation must be in [0, 1); got {self.noise_correlation}.")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"CEMConfig.discount must be in (0, 1]; got {self.discount}.")
        if self.execute not in ("best", "mean"):
            raise ValueError(f"CEMConfig.execute must be 'best' or 'mean'; got {self.execute!r}.")
        if self.warm_pad not in ("hold", "zero", "repeat"):
            raise ValueError(f"CEMConfig.warm_pad must be 'hold', 'zero' or 'repeat'; got {self.warm_pad!r}.")
        if self.scoring not in ("sum", "terminal"):
            raise ValueError(f"CEMConfig.scoring must be 'sum' or 'terminal'; got {self.scoring!r}.")
        if not callable(self.reward) and self.reward not in ("auto", "env", "dense", "sparse"):
            raise ValueError(
                f"CEMConfig.reward must be 'auto', 'env', 'dense', 'sparse' or a callable (obs, info) -> float; "
                f"got {self.reward!r}."
            )
        self.stage_loop.validate()


# ====================================================================== exact lean stepping
def lean_step(env: StageEnv, action: np.ndarray) -> tuple[int, bool, bool]:
    """One :meth:`StageEnv.step` without action checks, observation or info: ``(completed, unstable, terminated)``.

    ``action`` must already be a clipped float64 array of the action space's shape. The state
    (physics, stage flags, step count, potential, controller memory) ends exactly as after
    ``env.step(action)`` (both run :meth:`StageEnv._advance`); the step's dense reward is the
    change of ``env._potential``.
    """
    completed, unstable = env._advance(action)
    terminated = bool(env._stages_done.all())
    if terminated or unstable:
        env._needs_reset = True
    return completed, unstable, terminated


def make_scratch_env(env: gym.Env, overrides: dict[str, Any] | None = None) -> StageEnv:
    """A private copy of ``env.unwrapped`` (same class and constructor kwargs) for rollouts.

    The kwargs come from gymnasium's ``EzPickle`` record that every stagegym env keeps;
    ``render_mode`` is dropped (planning never needs presentation frames).
    """
    base = env.unwrapped
    if not isinstance(base, StageEnv):
        raise ValueError(f"the CEM sim planner needs a stagegym StageEnv; got {type(base).__name__}.")
    kwargs = getattr(base, "_ezpickle_kwargs", None)
    if kwargs is None:
        raise ValueError(
            f"{type(base).__name__} keeps no EzPickle kwargs, so the planner can not build a copy of it; "
            "subclass gymnasium.utils.EzPickle and record the constructor kwargs."
        )
    kwargs = {**kwargs, "render_mode": None, **(overrides or {})}
    scratch = type(base)(*getattr(base, "_ezpickle_args", ()), **kwargs)
    scratch.reset(seed=0)
    if scratch.get_state().shape != base.get_state().shape:
        raise ValueError(
            f"the scratch copy of {base.task.env_id} has a state of another size "
            f"({scratch.get_state().shape} vs {base.get_state().shape}); scratch_kwargs={overrides!r} "
            "must not change the model."
        )
    return scratch


def default_hold_dims(env: gym.Env) -> tuple[int, ...]:
    """The absolute (non-delta) action dimensions: the grip of the ABB desk arm, none otherwise."""
    from stagegym.envs.abb.base import AbbDeskEnv

    return (int(env.unwrapped.action_space.shape[0]) - 1,) if isinstance(env.unwrapped, AbbDeskEnv) else ()


def _find_reward_wrapper(env: gym.Env) -> EnvReward | LearnedReward | None:
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, (EnvReward, LearnedReward)):
            return e
        e = e.env
    return None


def _batch_obs(obs_list: list[Any]) -> Any:
    if isinstance(obs_list[0], dict):
        return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    return np.stack(obs_list)


# ====================================================================== the CEM search
@dataclass
class SearchResult:
    """One CEM search: the actions to execute now, the best sequence and its score, the final mean,
    the best score after each round, and the warm start (mean and best, shifted) for the next search."""

    actions: np.ndarray
    best: np.ndarray
    best_score: float
    mean: np.ndarray
    scores_per_iteration: list[float]
    next_mean: np.ndarray
    next_best: np.ndarray


def to_actions(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Clip to the action bounds and round to float32 (what a policy returns), kept as float64, so
    that the actions executed are exactly the ones scored."""
    return np.clip(x, low, high).astype(np.float32).astype(np.float64)


def sample_sequences(
    mean: np.ndarray, std: np.ndarray, n: int, rng: np.random.Generator, rho: float, low: np.ndarray, high: np.ndarray
) -> np.ndarray:
    """``n`` sequences ``mean + std * eps`` with AR(1) noise of coefficient ``rho`` along time (unit variance)."""
    horizon, dim = mean.shape
    eps = rng.standard_normal((n, horizon, dim))
    if rho > 0:
        scale = math.sqrt(1.0 - rho * rho)
        for t in range(1, horizon):
            eps[:, t] = rho * eps[:, t - 1] + scale * eps[:, t]
    return to_actions(mean + std * eps, low, high)


def cem_search(
    score: Callable[[np.ndarray], np.ndarray],
    mean: np.ndarray,
    cfg: CEMConfig,
    rng: np.random.Generator,
    low: np.ndarray,
    high: np.ndarray,
    prev_best: np.ndarray | None = None,
    hold_dims: Sequence[int] = (),
) -> SearchResult:
    """The cross-entropy method over action sequences ``(horizon, dim)``, shared by the sim and latent planners.

    ``hold_dims``: the absolute action dimensions (for ``cfg.warm_pad == "hold"``).
    ``score`` maps a batch ``(K, horizon, dim)`` to scores ``(K,)`` (higher is better). Each round
    scores the population: the current mean itself, on the first round the previous best
    sequence shifted (``prev_best``), and samples around the mean. The elites are the best of
    this round together with the ``keep_elites`` best of the previous one; the result is the best
    sequence of all rounds. Ties keep the earlier candidate (a stable sort), so the result is a
    function of the scores and the generator alone.
    """
    H, A = mean.shape
    std = np.full((H, A), cfg.init_std)
    pool_x = np.zeros((0, H, A))
    pool_s = np.zeros(0)
    per_iter: list[float] = []
    best_x, best_s = to_actions(mean, low, high), -np.inf
    for it in range(cfg.iterations):
        cand = sample_sequences(mean, std, cfg.population, rng, cfg.noise_correlation, low, high)
        cand[0] = to_actions(mean, low, high)
        if it == 0 and prev_best is not None and cfg.population > 1:
            cand[1] = prev_best
        scores = np.asarray(score(cand), dtype=np.float64)
        if scores.shape != (cfg.population,):
            raise ValueError(f"a CEM score function must return shape ({cfg.population},); got {scores.shape}.")
        all_x = np.concatenate([pool_x, cand])
        all_s = np.concatenate([pool_s, scores])
        order = np.argsort(-all_s, kind="stable")
        elites = all_x[order[: cfg.elites]]
        pool_x, pool_s = all_x[order[: cfg.keep_elites]], all_s[order[: cfg.keep_elites]]
        if float(all_s[order[0]]) > best_s:  # the best over all rounds, whatever keep_elites is
            best_x, best_s = all_x[order[0]], float(all_s[order[0]])
        per_iter.append(best_s)
        m = cfg.momentum
        mean = m * mean + (1 - m) * elites.mean(axis=0)
        std = np.maximum(m * std + (1 - m) * elites.std(axis=0), cfg.min_std)
    chosen = best_x if cfg.execute == "best" else to_actions(mean, low, high)
    k = cfg.replan_every

    def shift(x: np.ndarray) -> np.ndarray:
        if cfg.warm_pad == "repeat":
            tail = np.repeat(x[-1:], k, axis=0)
        else:
            tail = np.zeros((k, A))
            if cfg.warm_pad == "hold" and len(hold_dims):
                tail[:, list(hold_dims)] = x[-1, list(hold_dims)]
        return np.concatenate([x[k:], tail])

    return SearchResult(chosen[:k].copy(), best_x, best_s, mean, per_iter, shift(mean), to_actions(shift(best_x), low, high))


# ====================================================================== stage-wise loop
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


# ====================================================================== the planner
@dataclass
class PlanResult:
    """What one planning step found: the executed actions, the best sequence and its score, cost."""

    actions: np.ndarray
    best: np.ndarray
    best_score: float
    mean: np.ndarray
    scores_per_iteration: list[float]
    rollout_steps: int
    seconds: float


class CEMPlanner:
    """MPC-CEM bound to one env (see the module docstring); ``planner(obs) -> action``.

    Args:
        env: the env the policy acts in (possibly wrapped; the wrapper chain tells the run's reward).
        config: planner settings.
        stage_reward: the stage classifier of the stage-wise loop (default: the oracle).
        judge: the stage judge of the stage-wise loop (default: the oracle, ``info["stage"]``).
    """

    def __init__(
        self,
        env: gym.Env,
        config: CEMConfig | None = None,
        *,
        stage_reward: StageReward | None = None,
        judge: Judge | None = None,
    ) -> None:
        self.config = config = config if config is not None else CEMConfig()
        config.validate()
        self.env = env
        self.base: StageEnv = env.unwrapped
        self.scratch = make_scratch_env(env, config.scratch_kwargs)
        space = self.base.action_space
        self.low = space.low.astype(np.float64)
        self.high = space.high.astype(np.float64)
        self.action_dim = int(space.shape[0])
        self.hold_dims = default_hold_dims(self.base) if config.hold_dims is None else tuple(config.hold_dims)
        if any(not -self.action_dim <= d < self.action_dim for d in self.hold_dims):
            raise ValueError(f"CEMConfig.hold_dims {self.hold_dims} out of range for a {self.action_dim}-D action.")
        self._resolve_reward(env)
        self.stage_loop: StageLoop | None = None
        if config.stagewise:
            self.stage_loop = StageLoop(
                self.base.task.num_stages,
                config.stage_loop,
                stage_reward if stage_reward is not None else oracle_stage_reward,
                judge if judge is not None else oracle_judge,
            )
        self.stats = {"plans": 0, "rollout_steps": 0, "plan_seconds": 0.0}
        self.last_plan: PlanResult | None = None
        self.reset(config.seed)

    # ------------------------------------------------------------------ setup
    def _resolve_reward(self, env: gym.Env) -> None:
        """Decide how candidates are scored: a built-in state reward, a callable, or a reward model."""
        reward = self.config.reward
        self._reward_model: RewardModel | None = None
        self._reward_fn: RewardFn | None = None
        if callable(reward):
            self._reward_kind = "callable"
            self._reward_fn = reward
            return
        if reward == "auto":
            wrapper = _find_reward_wrapper(env)
            if isinstance(wrapper, EnvReward):
                reward = wrapper.kind
            elif isinstance(wrapper, LearnedReward):
                self._reward_kind = "model"
                self._reward_model = wrapper.model
                return
            else:
                reward = "env"
        if reward == "env":
            reward = self.scratch.reward_type
        self._reward_kind = reward  # "dense" or "sparse"

    def reset(self, seed: int | None = None) -> None:
        """Forget the plan and the stage loop (a new episode); reseed the sampler if ``seed`` is given."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        H, A = self.config.horizon, self.action_dim
        self._mean = np.zeros((H, A))
        self._prev_best: np.ndarray | None = None
        self._queue: list[np.ndarray] = []
        self._expected: list[np.ndarray] = []
        self._last_elapsed: int | None = None
        if self.stage_loop is not None:
            self.stage_loop.reset()

    # ------------------------------------------------------------------ acting
    def __call__(self, obs: Any) -> np.ndarray:
        base = self.base
        elapsed = int(base._elapsed)
        if elapsed == 0 and self._last_elapsed is not None:
            self.reset()  # a new episode: the old plan and stage progress mean nothing here
        if self._queue and not np.array_equal(base.get_state(), self._expected[0]):
            # the real env is not where the plan said it would be (another actor, a restored
            # state, an action wrapper): plan again from where it is
            self._queue, self._expected = [], []
        if not self._queue:
            result = self.plan(obs)
            self._expected = self._predict(result.actions)
            self._queue = list(result.actions[: len(self._expected)])
        self._last_elapsed = elapsed
        self._expected.pop(0)
        return self._queue.pop(0).astype(np.float32)

    def _predict(self, actions: np.ndarray) -> list[np.ndarray]:
        """States the real env must be in before each queued action (the first is the current one)."""
        root = self.base.get_state()
        states = [root]
        self.scratch.set_state(root)
        for a in actions[:-1]:
            _, unstable, terminated = lean_step(self.scratch, a)
            if unstable or terminated:
                break
            states.append(self.scratch.get_state())
        return states

    # ------------------------------------------------------------------ planning
    def plan(self, obs: Any = None) -> PlanResult:
        """Run CEM from the real env's current state; the real env is not modified."""
        cfg = self.config
        t0 = time.perf_counter()
        root = self.base.get_state()
        reward_stage = None
        if self.stage_loop is not None:
            self.scratch.set_state(root)
            reward_stage = self.stage_loop.update(self.env, self.scratch, obs, int(self.base._elapsed))
        steps = 0

        def score(cand: np.ndarray) -> np.ndarray:
            nonlocal steps
            scores, n = self.score(root, cand, reward_stage=reward_stage)
            steps += n
            return scores

        mean0 = self._mean if cfg.warm_start else np.zeros_like(self._mean)
        search = cem_search(
            score, mean0, cfg, self.rng, self.low, self.high, self._prev_best if cfg.warm_start else None, self.hold_dims
        )
        self._mean, self._prev_best = search.next_mean, search.next_best
        seconds = time.perf_counter() - t0
        self.stats["plans"] += 1
        self.stats["rollout_steps"] += steps
        self.stats["plan_seconds"] += seconds
        self.last_plan = PlanResult(
            search.actions, search.best, search.best_score, search.mean, search.scores_per_iteration, steps, seconds
        )
        return self.last_plan

    # ------------------------------------------------------------------ scoring
    def score(self, root: np.ndarray, candidates: np.ndarray, *, reward_stage: int | None = None) -> tuple[np.ndarray, int]:
        """Scores of a batch of action sequences ``(K, H, A)`` from state ``root``, and the env steps it took.

        ``reward_stage``: score with that stage's reward (the stage-wise loop) instead of the run's.

        ``"sum"``: the discounted sum of per-step rewards. A candidate that completes the task stops
        there (the episode would end); state scores (stage rewards, callables, reward models) then
        keep their final value for the remaining steps, so finishing early is never worse.
        ``"terminal"``: the last state alone: the stage reward, callable or reward model there, or for
        ``dense``/``sparse`` the potential gained / stages completed over the candidate (what their
        undiscounted sum is).
        """
        cfg = self.config
        env = self.scratch
        K, H, _ = candidates.shape
        terminal = cfg.scoring == "terminal"
        kind = self._reward_kind if reward_stage is None else "stage"
        stage_reward = self.stage_loop.stage_reward if reward_stage is not None else None
        stage_needs_obs = bool(getattr(stage_reward, "needs_obs", False))
        needs_obs = kind in ("callable", "model") or stage_needs_obs
        weights = cfg.discount ** np.arange(H)
        tail = np.concatenate([np.cumsum(weights[::-1])[::-1], [0.0]])  # tail[t] = sum of weights[t:]
        scores = np.zeros(K)
        deferred: list[tuple[int, float, Any]] = []  # (candidate, weight, obs) for the reward model
        steps = 0
        lean = cfg.lean
        for i in range(K):
            env.set_state(root)
            phi0 = prev_phi = env._potential
            stage0 = env.stage
            total = 0.0
            seq = candidates[i]
            for t in range(H):
                if lean:
                    completed, unstable, terminated = lean_step(env, seq[t])
                else:
                    obs, _, terminated, unstable, info = env.step(seq[t])
                    completed = info["stage_completed"]
                steps += 1
                if unstable:
                    total = UNSTABLE_SCORE
                    break
                final = terminated or t == H - 1
                if terminal and not final:
                    continue
                if kind == "dense":
                    if terminal:
                        total = env._potential - phi0
                    else:
                        total += weights[t] * (env._potential - prev_phi)
                        prev_phi = env._potential
                    continue
                if kind == "sparse":
                    if terminal:
                        total = float(env.stage - stage0)
                    elif completed >= 0:
                        total += weights[t]
                    continue
                # state scores: weight of this step (and of the rest of the horizon if the task ends here)
                w = 1.0 if terminal else float(tail[t] if terminated else weights[t])
                if lean and needs_obs:
                    obs = env._get_obs()
                    info = env._info(completed, unstable=False)
                if kind == "stage":
                    total += w * float(stage_reward(env, reward_stage, obs if stage_needs_obs else None))
                elif kind == "callable":
                    total += w * float(self._reward_fn(obs, info))
                else:  # the reward model scores every candidate's observations in one batch below
                    deferred.append((i, w, obs))
                if terminated:
                    break
            scores[i] = total
        if deferred:
            out = self._reward_model.score(_batch_obs([o for _, _, o in deferred]))
            rewards = np.asarray(out.reward, dtype=np.float64).reshape(-1)
            for (i, w, _), r in zip(deferred, rewards):
                if scores[i] != UNSTABLE_SCORE:
                    scores[i] += w * r
        return scores, steps


# ====================================================================== the agent
class CEMAgent(Agent):
    """MPC-CEM on the simulator: nothing to learn; ``policy(env)`` is a planner bound to that env.

    ``learn`` only records the seed and the Budget's ``planner_iterations`` (CEM rounds per
    planning step) for the planners it hands out.
    """

    name = "cem-sim"

    def __init__(
        self,
        config: CEMConfig | None = None,
        *,
        stage_reward: StageReward | None = None,
        judge: Judge | None = None,
    ) -> None:
        super().__init__()
        self.config = config if config is not None else CEMConfig()
        self.config.validate()
        self.stage_reward = stage_reward
        self.judge = judge

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        del make_env, log_dir
        self.config = replace(self.config, iterations=int(budget.planner_iterations), seed=int(seed))
        self.config.validate()
        self.stats.update({"train_steps": 0.0, "train_seconds": 0.0})

    def policy(self, env: gym.Env) -> Policy:
        return CEMPlanner(env, self.config, stage_reward=self.stage_reward, judge=self.judge)
