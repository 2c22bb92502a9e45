"""Model-predictive control with the cross-entropy method (CEM), the simulator itself as the model.

Why a simulator-model planner: it is the upper reference for the learned-model planner of the
BODA paper (``baselines/latent.py``): with a perfect model, how far does CEM planning on a
given reward get? It answers whether a reward (the env's own, or a learned one) can be planned
on at all, independently of how well a latent model was learned.

How it plans (:class:`CEMPlanner`):

* The planner keeps a private *scratch* twin of the env (:meth:`StageEnv.copy`, ``render_mode``
  dropped). Every candidate rollout starts with ``scratch.set_state(root)`` where ``root`` is the
  real env's ``get_state()``, so planning never touches the real env, and the rollouts are exact:
  ``set_state`` restores everything that determines the future, bit for bit.
* CEM over open-loop action sequences ``(horizon, action_dim)``: sample a population around a
  mean with per-step std (optionally AR(1)-correlated in time, so sustained motions such as
  closing the jaws are likelier), score them, refit mean and std to the elites (smoothed by
  ``momentum``), for ``iterations`` rounds. The best elites of a round are kept in the next
  round's pool (as in iCEM), so the best score can only grow. The best sequence found (or the
  mean) is executed for ``replan_every`` steps, then the plan is shifted by that much
  (warm start) and planning starts again from the new real state.
* Scoring reward (``CEMConfig.reward``): ``"auto"`` reads the run's reward from the env's wrapper
  chain (an :class:`~stagegym.wrappers.base.EnvReward` plugin gives ``sparse``/``dense``, a
  :class:`~stagegym.wrappers.base.LearnedReward` gives its reward model, scored from K copies of the
  live reward state, one batched call per time step; a wrapper that changes the reward in a way the
  planner cannot evaluate raises), else the env's own ``reward_type``; ``"env"``: the scratch env's own ``reward_type``;
  ``"dense"``/``"sparse"``; or a callable ``reward(obs, info) -> float``.
  ``scoring="sum"`` sums (discounted) per-step rewards, ``"terminal"`` scores only the last state
  of each candidate, so observation frames are built (rendered, for pixel envs) only there.
* Lean stepping (``lean=True``, default): candidates step through :meth:`StageEnv.simulate`, i.e.
  :meth:`StageEnv.step` minus action validation, observation building and the info dict, which the
  state rewards do not need. It is exact: a test checks that states and rewards match ``env.step``
  bit for bit. Observations and info are built (:meth:`StageEnv.observe`, :meth:`StageEnv.ground_truth`)
  only when the reward needs them. ``lean=False`` steps the scratch env through its public ``step``
  (slower; use it for an env subclass whose ``step`` does more than the base class).

* Learned rewards keep episodic state (smoothing, stage order, frame stacks, a stage machine). The
  planner never touches the live one: each candidate is scored from its own copy of the live reward
  state (:func:`~stagegym.contracts.tile_state`), so the live episode's rewards are bit-identical
  with and without planning in between (tested for every learned plugin). With ``scoring="terminal"``
  only the candidate's last observation is scored, from the live reward state.

* A policy prior (``prior=``, the ``cem-bc`` agent's behaviour clone): a candidate is then a sequence
  of *residuals* (in the action box, so a residual cannot undo a prior saturated at the opposite bound)
  added to the prior's action at every step of its rollout, ``a_t = clip(prior(s_t) + delta_t)``, with
  ``s_t`` the scratch env's state observation (:meth:`StageEnv.observe_state`); at ``t = 0`` it is the
  real env's, read once per plan (a family whose observation holds quantities of the last substep, such
  as the loader's actuator forces, has them recomputed by ``set_state``). The mean starts at zero (the
  first plan's candidate 0 is the prior's own rollout; later ones start from the shifted mean) and, with
  ``warm_pad`` ``"hold"`` or ``"zero"``, shifted plans are padded with zeros, so where the reward says
  nothing the planner follows the prior. The executed actions are the chosen residuals replayed from the
  same state (with ``execute="best"`` exactly what was scored). The prior must be a pure function of its
  input: it is called along every candidate and again in the replay.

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

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym.baselines.planning.config import CEMConfig, RewardFn, StageLoopConfig
from stagegym.baselines.planning.search import cem_search, to_actions
from stagegym.baselines.planning.stage_loop import Judge, StageLoop, StageReward, oracle_judge, oracle_stage_reward
from stagegym.contracts import Agent, Budget, EnvFactory, Policy, RewardModel, tile_state
from stagegym.envs.base import StageEnv, env_reward
from stagegym.envs.batched_sim import BatchedSim
from stagegym.wrappers.base import EnvReward, LearnedReward, find_reward_wrapper, reward_observation

#: the score a diverged candidate gets: below any real score, so it is chosen only if all diverge
UNSTABLE_SCORE = -1e6
#: a policy prior of the planner: a state observation (float32) -> an action (see the module docstring)
Prior = Callable[[np.ndarray], np.ndarray]


def make_scratch_env(env: gym.Env, overrides: dict[str, Any] | None = None) -> StageEnv:
    """A private twin of ``env.unwrapped`` for rollouts (:meth:`StageEnv.copy`, no render mode)."""
    base = env.unwrapped
    if not isinstance(base, StageEnv):
        raise ValueError(f"the CEM sim planner needs a stagegym StageEnv; got {type(base).__name__}.")
    try:
        return base.copy(**{"render_mode": None, **(overrides or {})})
    except ValueError as exc:
        raise ValueError(f"scratch_kwargs={overrides!r}: {exc}") from exc


def default_hold_dims(env: gym.Env) -> tuple[int, ...]:
    """The absolute (non-delta) action dimensions: the grip of the ABB desk arm, none otherwise."""
    from stagegym.envs.abb.base import AbbDeskEnv

    return (int(env.unwrapped.action_space.shape[0]) - 1,) if isinstance(env.unwrapped, AbbDeskEnv) else ()


@dataclass
class _Scoring:
    """What scoring one batch of candidates keeps per candidate (totals, potentials, model inputs)."""

    kind: str
    terminal: bool
    stage: int | None
    stage_reward: Any
    stage_needs_obs: bool
    weights: np.ndarray
    horizon: int
    totals: list[float]
    model_obs: list[list[dict[str, np.ndarray]]]
    model_w: list[list[float]]
    needs_obs: bool = False
    tail: np.ndarray | None = None
    phi0: list[float] | None = None
    prev_phi: list[float] | None = None
    stage0: list[int] | None = None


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
        prior: a policy prior (state observation -> action): candidates are residuals around its
            closed-loop actions (see the module docstring); needs ``threads=1``.
    """

    def __init__(
        self,
        env: gym.Env,
        config: CEMConfig | None = None,
        *,
        stage_reward: StageReward | None = None,
        judge: Judge | None = None,
        prior: Prior | None = None,
    ) -> None:
        self.config = config = config if config is not None else CEMConfig()
        config.validate()
        if prior is not None and config.threads != 1:
            raise ValueError("a CEM policy prior steps candidates one after another: set CEMConfig.threads=1.")
        self.prior = prior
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
        self._sim: BatchedSim | None = None
        self.reset(config.seed)

    # ------------------------------------------------------------------ setup
    def _resolve_reward(self, env: gym.Env) -> None:
        """Decide how candidates are scored: a built-in state reward, a callable, or a reward model."""
        reward = self.config.reward
        self._reward_model: RewardModel | None = None
        self._reward_wrapper: LearnedReward | None = None
        self._reward_fn: RewardFn | None = None
        if callable(reward):
            self._reward_kind = "callable"
            self._reward_fn = reward
            return
        if reward == "auto":
            wrapper = find_reward_wrapper(env)
            if isinstance(wrapper, EnvReward):
                reward = wrapper.kind
            elif isinstance(wrapper, LearnedReward):
                self._reward_kind = "model"
                self._reward_model = wrapper.model
                self._reward_wrapper = wrapper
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
        self._episode = self.base.episode
        if self.stage_loop is not None:
            self.stage_loop.reset()

    # ------------------------------------------------------------------ acting
    def __call__(self, obs: Any) -> np.ndarray:
        base = self.base
        if base.episode != self._episode:
            self.reset()  # a new episode: the old plan and stage progress mean nothing here
        if self._queue and not np.array_equal(base.get_state(), self._expected[0]):
            # the real env is not where the plan said it would be (another actor, a restored
            # state, an action wrapper): plan again from where it is
            self._queue, self._expected = [], []
        if not self._queue:
            result = self.plan(obs)
            self._expected = self._predict(result.actions)
            self._queue = list(result.actions[: len(self._expected)])
        self._expected.pop(0)
        return self._queue.pop(0).astype(np.float32)

    def _predict(self, actions: np.ndarray) -> list[np.ndarray]:
        """States the real env must be in before each queued action (the first is the current one)."""
        root = self.base.get_state()
        states = [root]
        self.scratch.set_state(root)
        for a in actions[:-1]:
            _, unstable, terminated = self.scratch.simulate(a)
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
            reward_stage = self.stage_loop.update(self.env, self.scratch, obs, self.base.elapsed_steps)
        steps = 0

        first = None if self.prior is None else self._prior_action(self.base.observe_state())
        extra = {} if first is None else {"prior_first": first}

        def score(cand: np.ndarray) -> np.ndarray:
            nonlocal steps
            scores, n = self.score(root, cand, reward_stage=reward_stage, **extra)
            steps += n
            return scores

        mean0 = self._mean if cfg.warm_start else np.zeros_like(self._mean)
        hold = () if self.prior is not None else self.hold_dims  # a residual's "hold" is zero: follow the prior
        search = cem_search(score, mean0, cfg, self.rng, self.low, self.high, self._prev_best if cfg.warm_start else None, hold)
        self._mean, self._prev_best = search.next_mean, search.next_best
        actions = search.actions if self.prior is None else self._prior_actions(root, search.actions, first)
        seconds = time.perf_counter() - t0
        self.stats["plans"] += 1
        self.stats["rollout_steps"] += steps
        self.stats["plan_seconds"] += seconds
        self.last_plan = PlanResult(actions, search.best, search.best_score, search.mean, search.scores_per_iteration, steps, seconds)
        return self.last_plan

    def _prior_action(self, state_obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.prior(state_obs), dtype=np.float64)

    def _with_prior(self, env: StageEnv, residual: np.ndarray, prior_action: np.ndarray | None = None) -> np.ndarray:
        """The action a residual stands for in ``env``'s current state: the prior's action (``prior_action``
        if given) plus it, clipped."""
        base = self._prior_action(env.observe_state()) if prior_action is None else prior_action
        return to_actions(base + residual, self.low, self.high)

    def _prior_actions(self, root: np.ndarray, residuals: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """The actions a residual sequence applies from ``root`` (as scored; it stops where the episode would)."""
        env = self.scratch
        env.set_state(root)
        out = []
        for t, r in enumerate(residuals):
            a = self._with_prior(env, r, first if t == 0 else None)
            out.append(a)
            _, unstable, terminated = env.simulate(a)
            if unstable or terminated:
                break
        return np.array(out)

    # ------------------------------------------------------------------ scoring
    def score(
        self, root: np.ndarray, candidates: np.ndarray, *, reward_stage: int | None = None, prior_first: np.ndarray | None = None
    ) -> tuple[np.ndarray, int]:
        """Scores of a batch of action sequences ``(K, H, A)`` from state ``root``, and the env steps it took.

        ``reward_stage``: score with that stage's reward (the stage-wise loop) instead of the run's.
        With a prior the sequences are residuals; ``prior_first``: the prior's action at ``root`` (from the
        real env's observation; default: from the scratch env's after ``set_state(root)``).

        ``"sum"``: the discounted sum of per-step rewards. A candidate that completes the task stops
        there (the episode would end); state scores (stage rewards, callables, reward models) then
        keep their final value for the remaining steps, so finishing early is never worse.
        ``"terminal"``: the last state alone: the stage reward, callable or reward model there, or for
        ``dense``/``sparse`` the potential gained / stages completed over the candidate (what their
        undiscounted sum is).
        """
        cfg = self.config
        K, H, _ = candidates.shape
        kind = self._reward_kind if reward_stage is None else "stage"
        stage_reward = self.stage_loop.stage_reward if reward_stage is not None else None
        ctx = _Scoring(
            kind=kind,
            terminal=cfg.scoring == "terminal",
            stage=reward_stage,
            stage_reward=stage_reward,
            stage_needs_obs=bool(getattr(stage_reward, "needs_obs", False)),
            weights=cfg.discount ** np.arange(H),
            horizon=H,
            totals=[0.0] * K,
            model_obs=[[] for _ in range(K)],
            model_w=[[] for _ in range(K)],
        )
        ctx.needs_obs = kind in ("callable", "model") or ctx.stage_needs_obs
        ctx.tail = np.concatenate([np.cumsum(ctx.weights[::-1])[::-1], [0.0]])  # tail[t] = sum of weights[t:]
        steps = 0
        if cfg.threads != 1:
            sim = self._batched_sim(K)
            ids = np.arange(K)
            sim.set_state(root, ids)
            envs = sim.envs
            ctx.phi0 = ctx.prev_phi = [envs[i].potential for i in range(K)]
            ctx.prev_phi = list(ctx.prev_phi)
            ctx.stage0 = [envs[i].stage for i in range(K)]
            alive = np.ones(K, dtype=bool)
            for t in range(H):
                ids = np.flatnonzero(alive)
                if not len(ids):
                    break
                # dense and sparse scores read only the twins' potential and stage: their MjData may stay behind the rows
                completed, unstable, terminated = sim.simulate(candidates[ids, t], ids, sync=kind not in ("dense", "sparse"))
                steps += len(ids)
                for i, c, u, term in zip(ids.tolist(), completed.tolist(), unstable.tolist(), terminated.tolist()):
                    alive[i] = self._score_step(ctx, i, envs[i], t, c, u, term)
        else:
            env = self.scratch
            lean = cfg.lean
            ctx.phi0, ctx.prev_phi, ctx.stage0 = [0.0] * K, [0.0] * K, [0] * K
            for i in range(K):
                env.set_state(root)
                ctx.phi0[i] = ctx.prev_phi[i] = env.potential
                ctx.stage0[i] = env.stage
                seq = candidates[i]
                for t in range(H):
                    obs = info = None
                    a = seq[t] if self.prior is None else self._with_prior(env, seq[t], prior_first if t == 0 else None)
                    if lean:
                        completed, unstable, terminated = env.simulate(a)
                    else:
                        obs, _, terminated, unstable, info = env.step(a)
                        completed = info["stage_completed"]
                    steps += 1
                    if not self._score_step(ctx, i, env, t, completed, unstable, terminated, obs, info):
                        break
        scores = np.array(ctx.totals, dtype=np.float64)
        if kind == "model":
            scores += self._score_model(ctx.model_obs, ctx.model_w, scores == UNSTABLE_SCORE)
        return scores, steps

    def _score_step(
        self, ctx: _Scoring, i: int, env: StageEnv, t: int, completed: int, unstable: bool, terminated: bool, obs: Any = None, info: Any = None
    ) -> bool:
        """Add step ``t`` of candidate ``i`` (now in ``env``) to its score; whether to step it on."""
        if unstable:
            ctx.totals[i] = UNSTABLE_SCORE
            return False
        final = terminated or t == ctx.horizon - 1
        if ctx.terminal and not final:
            return True
        kind = ctx.kind
        if kind in ("dense", "sparse"):
            if ctx.terminal:
                ctx.totals[i] = env.potential - ctx.phi0[i] if kind == "dense" else float(env.stage - ctx.stage0[i])
            else:
                ctx.totals[i] += ctx.weights[t] * env_reward(kind, completed, ctx.prev_phi[i], env.potential)
                ctx.prev_phi[i] = env.potential
            return True
        # state scores: weight of this step (and of the rest of the horizon if the task ends here)
        w = 1.0 if ctx.terminal else float(ctx.tail[t] if terminated else ctx.weights[t])
        if obs is None and ctx.needs_obs:
            obs = env.observe()
            info = env.ground_truth(completed)
        if kind == "stage":
            ctx.totals[i] += w * float(ctx.stage_reward(env, ctx.stage, obs if ctx.stage_needs_obs else None))
        elif kind == "callable":
            ctx.totals[i] += w * float(self._reward_fn(obs, info))
        else:  # the reward model scores all candidates in one batch per time step, in _score_model
            ctx.model_obs[i].append(reward_observation(self._reward_model, obs, env))
            ctx.model_w[i].append(w)
        return not terminated

    def _batched_sim(self, count: int) -> BatchedSim:
        """The twins the candidates step in (``threads != 1``), made on first use, grown when a round has more."""
        sim = self._sim
        if sim is None or len(sim) < count:
            if sim is not None:
                sim.close()
            overrides = {k: v for k, v in (self.config.scratch_kwargs or {}).items()}
            sim = self._sim = BatchedSim(self.base, count, num_threads=self.config.threads, **overrides)
        return sim

    def close(self) -> None:
        """Stop the batched sim's threads (``threads != 1``); the planner can still plan (it makes a new one)."""
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    def _score_model(self, obs: list[list[dict[str, np.ndarray]]], weights: list[list[float]], unstable: np.ndarray) -> np.ndarray:
        """Weighted reward-model returns of K candidates, each from its own copy of the live reward state.

        Step ``t`` of every candidate is scored in one batched call; a candidate that ended earlier
        repeats its last observation with weight 0, so the batch keeps its shape. The live state
        (the wrapper's) is only read.
        """
        K = len(obs)
        out = np.zeros(K)
        live = [i for i in range(K) if obs[i] and not unstable[i]]
        if not live:
            return out
        state = tile_state(self._reward_wrapper.reward_state, len(live))
        longest = max(len(obs[i]) for i in live)
        keys = obs[live[0]][0].keys()
        for t in range(longest):
            batch = {k: np.concatenate([obs[i][min(t, len(obs[i]) - 1)][k] for i in live]) for k in keys}
            result, state = self._reward_model.score(batch, state)
            r = np.asarray(result.reward, dtype=np.float64).reshape(-1)
            for j, i in enumerate(live):
                if t < len(weights[i]):
                    out[i] += weights[i][t] * r[j]
        return out


# ====================================================================== the agent
class CEMAgent(Agent):
    """MPC-CEM on the simulator: nothing to learn; ``policy(env)`` is a planner bound to that env.

    ``learn`` only records the seed and the Budget's ``planner_iterations`` (CEM rounds per
    planning step) for the planners it hands out.
    """

    name = "cem-sim"
    cost = 3
    doc = "CEM planning in the simulator (get_state/set_state)"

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


class CEMBCAgent(CEMAgent):
    """MPC-CEM on the simulator around a behaviour clone: candidates are residuals added to the clone's
    closed-loop actions (the planner's ``prior``), scored by the run's reward like ``cem-sim``.

    ``learn`` fits the clone (:class:`~stagegym.baselines.bc.BCAgent`: ``demos`` expert demonstrations,
    the Budget's ``extras["demos"]`` if given, from seed ``100_000 + 1000 * seed`` as BC's own run) and
    takes the planner's CEM rounds from the Budget's ``planner_iterations``, as ``cem-sim`` does. Why: a
    planner that searches open-loop sequences from scratch finds frames a learned reward over-rates (states
    no demonstration shows); one that stays near the demonstrated motion asks the reward about states like
    the ones it was fitted on.

    ``config``: a :class:`CEMConfig` replaces :meth:`default_config` whole; a dict (a grid file's
    ``[agent_kwargs.cem-bc.config]``) overrides some of its fields.
    """

    name = "cem-bc"
    cost = 3
    doc = "CEM on the simulator around a behaviour clone (residual actions)"

    @staticmethod
    def default_config() -> CEMConfig:
        """The planner's settings for a residual search (a fresh object each call): Table I's budget, and a
        narrower sampling std than cem-sim's 0.5."""
        return CEMConfig(population=16, elites=4, iterations=2, horizon=10, replan_every=3, init_std=0.25, scoring="terminal")

    def __init__(
        self,
        config: Any = None,  # a CEMConfig or a dict of its fields (typed Any: the bench passes a grid's dict as is)
        *,
        demos: int = 10,
        noise: float = 0.1,
        epochs: int = 60,
        stage_reward: StageReward | None = None,
        judge: Judge | None = None,
    ) -> None:
        if config is None or isinstance(config, CEMConfig):
            cfg = config if config is not None else self.default_config()
        else:
            fields = dict(config)
            if isinstance(fields.get("stage_loop"), dict):
                fields["stage_loop"] = StageLoopConfig(**fields["stage_loop"])
            try:
                cfg = replace(self.default_config(), **fields)
            except TypeError as exc:
                raise ValueError(f"cem-bc config {sorted(fields)}: {exc}; the fields are CEMConfig's.") from exc
        if cfg.threads != 1:
            raise ValueError("cem-bc steps candidates one after another around its prior: set CEMConfig.threads=1.")
        super().__init__(cfg, stage_reward=stage_reward, judge=judge)
        self.demos, self.noise, self.epochs = int(demos), float(noise), int(epochs)
        self.clone = None

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        from stagegym.baselines.bc import BCAgent

        t0 = time.perf_counter()
        bc = BCAgent(episodes=self.demos, noise=self.noise, epochs=self.epochs)
        bc.learn(make_env, budget=budget, seed=seed, log_dir=log_dir)
        self.clone = bc.net
        super().learn(make_env, budget=budget, seed=seed)
        self.stats.update({**bc.stats, "train_seconds": time.perf_counter() - t0})

    def policy(self, env: gym.Env) -> Policy:
        if self.clone is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        return CEMPlanner(env, self.config, stage_reward=self.stage_reward, judge=self.judge, prior=self.clone.predict)
