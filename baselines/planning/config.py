"""Settings of the planners: :class:`CEMConfig` (the CEM search and the sim planner) and
:class:`StageLoopConfig` (BODA's stage-wise loop)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

RewardName = Literal["auto", "env", "dense", "sparse"]
#: a reward on one (observation, info) pair, as the scratch env reports them after a step
RewardFn = Callable[[Any, dict[str, Any]], float]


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
        threads: how candidates are stepped. 1: one after another on one scratch env. Otherwise all
            of a round's candidates step together in a :class:`~stagegym.envs.batched_sim.BatchedSim`
            (one twin per candidate, physics on MuJoCo's threads, the family's batched controller) on
            ``threads`` shards (0: one per CPU). Scores are bit-identical either way; needs ``lean``.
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
    threads: int = 1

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
        if not isinstance(self.threads, (int, np.integer)) or self.threads < 0:
            raise ValueError(f"CEMConfig.threads must be 1 (sequential), 0 (all CPUs) or more; got {self.threads!r}.")
        if self.threads != 1 and not self.lean:
            raise ValueError("CEMConfig.threads != 1 steps candidates through the batched simulate: it needs lean=True.")
        self.stage_loop.validate()
