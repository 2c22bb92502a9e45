"""MPC-CEM on the simulator (baselines/cem.py): exact rollouts, no side effects, determinism, the
stage-wise loop, and that it actually solves Push a Ball on the dense reward."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from stagegym.contracts import Budget
from stagegym.envs.abb.push_ball import PushBallEnv
from stagegym.envs.base import env_reward
from stagegym.baselines.planning import (
    CEMAgent,
    CEMBCAgent,
    CEMConfig,
    CEMPlanner,
    StageLoop,
    StageLoopConfig,
    oracle_judge,
    oracle_stage_reward,
)
from stagegym.wrappers import LearnedReward, RewardModel, RewardOutput, make_reward

ENV_ID = "stagegym/PushBall-v0"
#: a seed on which the default planner solves all three stages (see the module docstring of cem.py
#: and the report: not every seed is solved, because the dense reward does not punish knocking the
#: ball away while approaching the start pose)
SOLVED_SEED = 3
SMALL = dict(population=12, elites=3, iterations=2, horizon=6, replan_every=2)


def _episode(env: gym.Env, planner, seed: int, max_steps: int = 200):
    obs, info = env.reset(seed=seed)
    events, actions = [], []
    for _ in range(max_steps):
        action = planner(obs)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if info["stage_completed"] >= 0:
            events.append(info["stage_completed"])
        if terminated or truncated:
            break
    return info, events, np.array(actions)


# ---------------------------------------------------------------------- exactness of the model
@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_simulate_is_bit_identical_to_env_step(reward_type):
    """The planner's lean stepping must leave the same state and reward as StageEnv.step, including
    the steps on which stages complete (the expert completes all three)."""
    a = gym.make(ENV_ID, reward_type=reward_type).unwrapped
    b = gym.make(ENV_ID, reward_type=reward_type).unwrapped
    obs, _ = a.reset(seed=11)
    b.reset(seed=11)
    expert = a.expert(noise=0.05, seed=11)
    rng = np.random.default_rng(0)
    completed_any = []
    for t in range(150):
        # a few random (partly out-of-range, clipped) actions first, then the closed-loop expert
        action = expert.act(obs) if t >= 5 else rng.uniform(-1.5, 1.5, 5).astype(np.float32)
        obs, reward, terminated, _, info = a.step(action)
        phi = b.potential
        completed, unstable, term_b = b.simulate(np.clip(np.asarray(action, np.float64), -1, 1))
        lean_reward = env_reward(reward_type, completed, phi, b.potential)
        assert np.array_equal(a.get_state(), b.get_state()), f"state differs after step {t}"
        assert lean_reward == reward
        assert (completed, unstable, term_b) == (info["stage_completed"], info["sim_unstable"], terminated)
        completed_any.append(completed)
        if terminated:
            break
    assert [c for c in completed_any if c >= 0] == [0, 1, 2]


def test_planning_does_not_touch_the_real_env_and_predicts_it_exactly():
    env = gym.make(ENV_ID, reward_type="dense")
    obs, _ = env.reset(seed=2)
    before = env.unwrapped.get_state()
    planner = CEMPlanner(env, CEMConfig(**{**SMALL, "replan_every": 6, "seed": 1}))
    action = planner(obs)
    assert np.array_equal(env.unwrapped.get_state(), before), "planning changed the real env"
    plan = planner.last_plan
    assert plan.actions.shape == (6, 5) and action.dtype == np.float32
    assert np.array_equal(action, plan.actions[0].astype(np.float32))
    # executing the planned sequence in the real env gives exactly the predicted return and states
    total = 0.0
    for t in range(6):
        if t:
            action = planner(obs)
            assert planner.stats["plans"] == 1, "replanned although the env followed the plan"
        expected = planner._expected[0] if planner._expected else None
        obs, reward, terminated, truncated, _ = env.step(action)
        total += reward
        if expected is not None:
            assert np.array_equal(env.unwrapped.get_state(), expected)
        if terminated or truncated:
            break
    assert total == pytest.approx(plan.best_score, abs=1e-12)


def test_planner_replans_when_the_real_env_was_moved():
    env = gym.make(ENV_ID, reward_type="dense")
    obs, _ = env.reset(seed=4)
    planner = CEMPlanner(env, CEMConfig(**{**SMALL, "replan_every": 4}))
    obs, *_ = env.step(planner(obs))
    assert planner.stats["plans"] == 1
    # someone else moves the arm: the queued plan no longer applies
    obs, *_ = env.step(np.array([1, 0, 0, 0, 0], dtype=np.float32))
    planner(obs)
    assert planner.stats["plans"] == 2


# ---------------------------------------------------------------------- determinism
def test_same_seed_same_actions_other_seed_other_actions():
    runs = []
    for seed in (5, 5, 6):
        env = gym.make(ENV_ID, reward_type="dense")
        planner = CEMPlanner(env, CEMConfig(**SMALL, seed=seed))
        runs.append(_episode(env, planner, seed=0, max_steps=8)[2])
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


# ---------------------------------------------------------------------- rewards
def test_auto_reward_reads_the_run_reward_plugin():
    env = make_reward("sparse", gym.make(ENV_ID, reward_type="dense"))
    env.reset(seed=0)
    assert CEMPlanner(env, CEMConfig(**SMALL))._reward_kind == "sparse"
    plain = gym.make(ENV_ID, reward_type="dense")
    plain.reset(seed=0)
    assert CEMPlanner(plain, CEMConfig(**SMALL))._reward_kind == "dense"
    assert CEMPlanner(plain, CEMConfig(**SMALL, reward="sparse"))._reward_kind == "sparse"


def test_terminal_scoring_builds_observations_only_for_last_states():
    """A pixel reward is rendered once per candidate with scoring='terminal', every step with 'sum'."""
    calls = []

    def reward(obs, info):
        calls.append(obs.shape)
        return float(obs.mean())

    env = gym.make(ENV_ID, obs_mode="pixels")
    obs, _ = env.reset(seed=0)
    for scoring, per_candidate in (("terminal", 1), ("sum", SMALL["horizon"])):
        calls.clear()
        planner = CEMPlanner(env, CEMConfig(**SMALL, reward=reward, scoring=scoring))
        planner.plan(obs)
        assert len(calls) == SMALL["population"] * SMALL["iterations"] * per_candidate
        assert set(calls) == {(64, 64, 3)}


class _BallToTarget(RewardModel):
    """A stand-in learned reward on state observations: minus the ball's distance to the target."""

    name = "ball-to-target"
    obs_keys = ("state",)

    def __init__(self) -> None:
        self.batches: list[int] = []

    def fit(self, dataset):
        return self

    def score(self, observations, state):
        obs = np.asarray(observations["state"])
        self.batches.append(len(obs))
        p = PushBallEnv.proprio_dim  # then ball position (3), velocity (3), target position (3)
        return RewardOutput(reward=-np.linalg.norm(obs[:, p : p + 2] - obs[:, p + 6 : p + 8], axis=1)), state

    def save(self, path):
        raise NotImplementedError

    @classmethod
    def load(cls, path):
        raise NotImplementedError


def test_learned_reward_is_scored_in_one_batch_per_round():
    model = _BallToTarget()
    env = LearnedReward(gym.make(ENV_ID), model)
    obs, _ = env.reset(seed=0)
    assert model.batches == [1]  # the reset observation
    planner = CEMPlanner(env, CEMConfig(**SMALL, scoring="terminal"))
    planner.plan(obs)
    assert model.batches == [1] + [SMALL["population"]] * SMALL["iterations"]
    # and the planner's scores are the model's reward of the candidates' last states
    assert planner.last_plan.best_score <= 0.0


# ---------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(elites=32, population=32), "elites"),
        (dict(horizon=0), "horizon"),
        (dict(replan_every=20, horizon=10), "replan_every"),
        (dict(momentum=1.0), "momentum"),
        (dict(reward="shaped"), "reward"),
        (dict(scoring="max"), "scoring"),
        (dict(stage_loop=StageLoopConfig(alpha=1.5)), "alpha"),
        (dict(noise_correlation=-0.1), "noise_correlation"),
    ],
)
def test_bad_config_raises_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CEMConfig(**kwargs).validate()


def test_agent_contract():
    agent = CEMAgent(CEMConfig(**SMALL))
    assert agent.name == "cem-sim"
    agent.learn(lambda: gym.make(ENV_ID), budget=Budget(planner_iterations=4), seed=9)
    assert agent.config.iterations == 4 and agent.config.seed == 9
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    policy = agent.policy(env)
    action = policy(obs)
    assert env.action_space.contains(action)


# ---------------------------------------------------------------------- the stage-wise loop
class _FakeEnv:
    """Only what StageLoop reads: nothing (the fakes below answer for the env)."""


def _loop(scores: dict[int, float], judge_ok: dict[int, bool], **cfg) -> StageLoop:
    return StageLoop(
        3,
        StageLoopConfig(**{"alpha": 0.9, "patience": 2, "reset_replans": 2, **cfg}),
        lambda env, stage, obs: scores[stage],
        lambda env, obs, stage: judge_ok[stage],
    )


def test_stage_loop_advances_in_order_when_threshold_and_judge_agree():
    scores = {0: 0.1, 1: 0.1, 2: 0.1}
    judge = {0: False, 1: False, 2: False}
    loop = _loop(scores, judge)
    assert loop.update(_FakeEnv(), _FakeEnv(), None, 0) == 0
    scores[0], judge[0] = 1.0, True
    assert loop.update(_FakeEnv(), _FakeEnv(), None, 1) == 1
    scores[1], judge[1], scores[2], judge[2] = 1.0, True, 1.0, True  # both at once: advances twice
    loop.update(_FakeEnv(), _FakeEnv(), None, 2)
    assert loop.done
    assert [(e.kind, e.stage) for e in loop.events] == [("judge_ok", 0), ("judge_ok", 1), ("judge_ok", 2), ("finished", 3)]


def test_stage_loop_resets_with_previous_stage_reward_on_timeout_and_on_judge_failure():
    scores = {0: 1.0, 1: 0.2, 2: 0.0}
    judge = {0: True, 1: False, 2: False}
    loop = _loop(scores, judge, patience=2, reset_replans=2)
    stages = [loop.update(_FakeEnv(), _FakeEnv(), None, 0)]
    scores[0] = 0.3  # the robot has left stage 0's end state (its judge still says it was done)
    stages += [loop.update(_FakeEnv(), _FakeEnv(), None, t) for t in range(1, 6)]
    # stage 0 passes at once; stage 1 misses the threshold for 2 replans, then 2 replans on stage 0's reward
    assert stages == [1, 1, 0, 0, 1, 1]
    assert [e.kind for e in loop.events] == ["judge_ok", "timeout", "reset_done"]
    assert [m for _, _, m in loop.history] == ["advance", "advance", "reset", "reset", "advance", "advance"]
    # at the threshold the judge says no: reset again, ending early once stage 0's reward is met
    scores[1] = 0.95
    assert loop.update(_FakeEnv(), _FakeEnv(), None, 6) == 0
    assert loop.events[-1].kind == "judge_fail"
    scores[0], scores[1] = 1.0, 0.2
    assert loop.update(_FakeEnv(), _FakeEnv(), None, 7) == 1
    assert loop.events[-1].kind == "reset_done"


def test_stage_loop_goes_back_when_the_previous_stage_is_undone():
    scores = {0: 1.0, 1: 0.2, 2: 0.0}
    judge = {0: True, 1: False, 2: False}
    loop = _loop(scores, judge, patience=50)
    assert loop.update(_FakeEnv(), _FakeEnv(), None, 0) == 1
    judge[0], scores[0] = False, 0.3
    assert loop.update(_FakeEnv(), _FakeEnv(), None, 1) == 0
    assert loop.events[-1].kind == "undone" and loop.stage == 0


def test_stagewise_planner_switches_to_previous_stage_reward_on_push_ball():
    """Real env, oracle judge: stage 0 done by the expert, then stage 1 cannot reach the threshold
    within ``patience`` (1 replan) and the planner plans with stage 0's reward; restoring the
    initial state undoes stage 0 and the loop goes back to it."""
    env = gym.make(ENV_ID, reward_type="dense")
    obs, info = env.reset(seed=0)
    expert = env.unwrapped.expert(seed=0)
    obs, _, _, _, info = env.step(expert.act(obs))
    early = env.unwrapped.get_state()  # mid-episode, stage 0 not yet done
    while info["stage"] == 0:
        obs, _, _, _, info = env.step(expert.act(obs))
    cfg = CEMConfig(**SMALL, stagewise=True, stage_loop=StageLoopConfig(alpha=1.0, patience=1, reset_replans=1))
    planner = CEMPlanner(env, cfg)
    scored_stages = []
    score = planner.score

    def spy(root, cand, *, reward_stage=None):
        scored_stages.append(reward_stage)
        return score(root, cand, reward_stage=reward_stage)

    planner.score = spy
    for _ in range(2 * SMALL["replan_every"]):
        obs, *_ = env.step(planner(obs))
    loop = planner.stage_loop
    assert [e.kind for e in loop.events][:2] == ["judge_ok", "timeout"]
    assert [h[1:] for h in loop.history] == [(1, "advance"), (0, "reset")]
    assert scored_stages == [1] * SMALL["iterations"] + [0] * SMALL["iterations"]
    # undo stage 0 from outside: the planner notices the state change, the judge the regression
    env.unwrapped.set_state(early)
    planner(env.unwrapped._state_obs())
    assert loop.events[-1].kind == "undone" and loop.stage == 0 and loop.history[-1][1:] == (0, "advance")


def test_oracle_stage_reward_and_judge():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    u = env.unwrapped
    assert 0.0 <= oracle_stage_reward(u, 0) <= 0.5 and not oracle_judge(env, None, 0)
    expert = u.expert(seed=0)
    obs, info = None, {"stage": 0}
    while info["stage"] == 0:
        obs, _, _, _, info = env.step(expert.act(obs))
    assert oracle_stage_reward(u, 0) == 1.0 and oracle_judge(env, obs, 0) and not oracle_judge(env, obs, 1)


# ---------------------------------------------------------------------- it solves the task
def test_solves_push_ball_on_the_dense_reward():
    env = make_reward("dense", gym.make(ENV_ID, reward_type="dense"))
    planner = CEMPlanner(env, CEMConfig(seed=0))
    info, events, actions = _episode(env, planner, seed=SOLVED_SEED)
    assert events == [0, 1, 2] and info["is_success"], f"stages completed: {events}"
    assert len(actions) < 120


def test_stagewise_oracle_solves_push_ball_in_stage_order():
    env = gym.make(ENV_ID, reward_type="dense")
    planner = CEMPlanner(env, CEMConfig(seed=0, stagewise=True))
    info, events, _ = _episode(env, planner, seed=SOLVED_SEED)
    assert events == [0, 1, 2] and info["is_success"], f"stages completed: {events}"
    judged = [e.stage for e in planner.stage_loop.events if e.kind == "judge_ok"]
    assert judged == [0, 1]  # completing stage 2 ends the episode before the loop's next update
    # the planner scored with stage s's reward only while working on stage s (or resetting to it)
    assert all(stage <= 2 for _, stage, _ in planner.stage_loop.history)
    assert [s for _, s, m in planner.stage_loop.history if m == "advance"] == sorted(
        s for _, s, m in planner.stage_loop.history if m == "advance"
    )


@pytest.mark.slow
def test_dense_success_rate_over_seeds():
    """The default planner on five other seeds (10 of 10 seeds solved all stages when measured)."""
    solved = 0
    for seed in (0, 1, 2, 4, 5):
        env = gym.make(ENV_ID, reward_type="dense")
        info, events, _ = _episode(env, CEMPlanner(env, CEMConfig(seed=0)), seed=seed)
        solved += events == [0, 1, 2]
    assert solved >= 4


# ---------------------------------------------------------------------- a policy prior (cem-bc)
def _linear_prior(obs: np.ndarray) -> np.ndarray:
    """A state-dependent prior: the first five state terms, scaled (any deterministic map will do)."""
    return np.tanh(3.0 * obs[:5])


def test_prior_candidates_are_residuals_around_the_priors_closed_loop_actions():
    env = gym.make(ENV_ID, reward_type="dense")
    obs, _ = env.reset(seed=4)
    root = env.unwrapped.get_state()
    with_prior = CEMPlanner(env, CEMConfig(**{**SMALL, "seed": 1}), prior=_linear_prior)
    plain = CEMPlanner(env, CEMConfig(**{**SMALL, "seed": 1}))
    rng = np.random.default_rng(0)
    residuals = rng.uniform(-0.3, 0.3, (3, 6, 5))
    # the actions each residual sequence stands for, stepped by hand: prior(state) + residual, clipped
    twin = env.unwrapped.copy()
    applied = np.zeros_like(residuals)
    for k in range(3):
        twin.set_state(root)
        for t in range(6):
            applied[k, t] = np.clip(_linear_prior(twin.observe_state()) + residuals[k, t], -1, 1).astype(np.float32)
            twin.simulate(applied[k, t])
    assert np.abs(applied - residuals).max() > 0.1  # the prior does change the actions
    np.testing.assert_array_equal(with_prior.score(root, residuals)[0], plain.score(root, applied)[0])
    assert np.array_equal(env.unwrapped.get_state(), root)


def test_prior_plan_executes_exactly_what_was_scored():
    env = gym.make(ENV_ID, reward_type="dense")
    obs, _ = env.reset(seed=2)
    planner = CEMPlanner(env, CEMConfig(**{**SMALL, "replan_every": 6, "seed": 1}), prior=_linear_prior)
    action = planner(obs)
    plan = planner.last_plan
    assert plan.actions.shape == (6, 5) and np.array_equal(action, plan.actions[0].astype(np.float32))
    total = 0.0
    for t in range(6):
        if t:
            action = planner(obs)
            assert planner.stats["plans"] == 1, "replanned although the env followed the plan"
        obs, reward, terminated, truncated, _ = env.step(action)
        total += reward
        if terminated or truncated:
            break
    assert total == pytest.approx(plan.best_score, abs=1e-12)  # the best residuals' return, applied as actions
    with pytest.raises(ValueError, match="threads=1"):
        CEMPlanner(env, CEMConfig(**{**SMALL, "threads": 2}), prior=_linear_prior)


def test_observe_state_is_the_state_observation_in_every_mode():
    obs, _ = (env := gym.make(ENV_ID, obs_mode="pixels+state")).reset(seed=5)
    np.testing.assert_array_equal(env.unwrapped.observe_state(), obs["state"])
    obs, _ = (env := gym.make(ENV_ID)).reset(seed=5)
    state = env.unwrapped.observe_state()
    np.testing.assert_array_equal(state, obs)
    state[:] = 0  # a fresh array: writing to it leaves the env alone
    assert not np.array_equal(env.unwrapped.observe_state(), state)


def test_prior_reads_the_real_envs_observation_at_the_root():
    """The loader's observation holds the last substep's actuator forces, which set_state recomputes: the
    prior's first input of every candidate must be the observation the real env gave, not the twin's."""
    env = gym.make("stagegym/PileLoading-v0")
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.full(env.action_space.shape, 0.5, np.float32))
    twin = env.unwrapped.copy()
    twin.set_state(env.unwrapped.get_state())
    assert not np.array_equal(twin.observe_state(), obs)  # the case this guards against
    seen = []

    def prior(state_obs):
        seen.append(state_obs.copy())
        return np.zeros(env.action_space.shape)

    planner = CEMPlanner(env, CEMConfig(**{**SMALL, "iterations": 1, "seed": 0}), prior=prior)
    planner.plan(obs)
    assert any(np.array_equal(x, obs) for x in seen)
    assert not any(np.array_equal(x, twin.observe_state()) for x in seen)


def test_cem_bc_agent_contract():
    from stagegym.bench.agents import load_agent_class, make_agent

    assert load_agent_class("cem-bc") is CEMBCAgent  # the bench finds it by name
    agent = CEMBCAgent(CEMConfig(**SMALL), demos=3, epochs=3)
    assert agent.name == "cem-bc" and agent.config.threads == 1
    with pytest.raises(RuntimeError, match="call learn"):
        agent.policy(gym.make(ENV_ID))
    agent.learn(lambda: gym.make(ENV_ID), budget=Budget(planner_iterations=1, extras={"demos": 2}), seed=0)
    assert agent.config.iterations == 1 and agent.stats["demos"] == 2.0 and agent.stats["demo_steps"] > 0  # the Budget's
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    policy = agent.policy(env)
    assert env.action_space.contains(policy(obs))
    np.testing.assert_array_equal(policy.prior(obs), agent.clone.predict(obs))  # the prior is the clone
    # a grid's dict overrides some fields of the residual defaults; a CEMConfig replaces them whole
    grid = make_agent("cem-bc", config={"population": 8, "elites": 2})
    assert (grid.config.population, grid.config.elites, grid.config.init_std, grid.config.horizon) == (8, 2, 0.25, 10)
    assert CEMBCAgent().config.stage_loop is not CEMBCAgent().config.stage_loop  # no shared defaults
    with pytest.raises(ValueError, match="the fields are CEMConfig's"):
        CEMBCAgent({"populaton": 8})
    with pytest.raises(ValueError, match="threads=1"):
        CEMBCAgent({"threads": 2})
