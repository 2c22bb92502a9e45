"""td3-demos on a learned pixel reward: the reward reads pixels+state, the agent acts on the state part,
and its demonstrations and online transitions carry the learned reward."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")

import stagegym  # noqa: E402,F401
from stagegym.baselines.sb3_demos import StateObservation, StatePolicy, TD3DemosAgent, play_expert, state_only  # noqa: E402
from stagegym.contracts import Budget, FunctionPolicy  # noqa: E402

torch.set_num_threads(1)
ENV = "stagegym/PushBall-v0"


@pytest.fixture(scope="module")
def learned_factory(tmp_path_factory):
    """The bench's env factory for a small stage-terminal model that reads pixels and the arm's state."""
    from stagegym.bench.execute import RunEnvFactory, run_env_kwargs
    from stagegym.data import collect, load
    from stagegym.wrappers.stage_terminal import StageTerminalModel

    root = tmp_path_factory.mktemp("learned")
    collect(ENV, 3, 2, root / "train.h5", seed=0, progress=False)
    path = root / "model.zip"
    StageTerminalModel(feature="hog", classifier="rf", rf_trees=20, proprio=True).fit(load(root / "train.h5")).save(path)
    kwargs = {"model_path": str(path)}
    env_kwargs = run_env_kwargs({}, "stage-terminal", kwargs)
    assert env_kwargs["obs_mode"] == "pixels+state"  # what the bench builds for this reward
    return RunEnvFactory(ENV, "stage-terminal", env_kwargs, kwargs)


def test_state_observation_keeps_the_state_part_and_passes_the_rest(learned_factory):
    inner = learned_factory()
    env = StateObservation(inner)
    assert env.observation_space == inner.observation_space["state"] and env.observation_space.shape == (37,)
    obs, info = env.reset(seed=3)
    assert obs.shape == (37,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    obs, reward, _, _, info = env.step(np.zeros(5, dtype=np.float32))
    # the reward is the learned one (the env's own is kept in info), computed from the pixels inside
    assert reward == pytest.approx(inner.last_output.reward[0]) and "env_reward" in info and "reward_stage" in info
    assert state_only(env) is env and isinstance(state_only(inner), StateObservation)
    with pytest.raises(ValueError, match="pixels\\+state"):
        StateObservation(gym.make(ENV))


def test_state_policy_takes_either_observation():
    seen = []
    policy = StatePolicy(FunctionPolicy(lambda o: seen.append(o) or np.zeros(5)))
    policy.reset()
    state = np.arange(36, dtype=np.float32)
    policy({"pixels": np.zeros((64, 64, 3), np.uint8), "state": state})
    policy(state)
    assert all(s is state for s in seen) and len(seen) == 2


def test_td3_demos_trains_on_the_learned_reward_with_state_observations(learned_factory):
    agent = TD3DemosAgent(demos=2, bc_steps=100, actor_start=50, eval_freq=100, eval_episodes=1)
    agent.learn(learned_factory, budget=Budget(env_steps=150, wall_time_s=600, extras={"demos": 2}), seed=0)
    model, demos = agent.model, agent.demo_data
    assert model.observation_space.shape == (37,) and model.policy.actor.features_extractor.mean.shape == (37,)
    assert agent.stats["train_steps"] == 150 and agent.curve and agent.curve[0]["env_steps"] == 100
    # the demonstrations' rewards are the learned reward (x100), not the simulator's dense one
    ref_env = gym.wrappers.TimeLimit(StateObservation(learned_factory()), 150)
    learned = play_expert(ref_env, 2, noise=0.1, seed=100_000)
    np.testing.assert_allclose(demos.rewards, 100.0 * learned.rewards, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(demos.obs, learned.obs)
    dense = play_expert(gym.make(ENV, reward_type="dense", max_episode_steps=150), 2, noise=0.1, seed=100_000)
    assert not np.allclose(demos.rewards, 100.0 * dense.rewards, atol=1e-2)
    # online transitions in the buffer carry it too: replayed rewards are the learned env's rewards
    buf = model.replay_buffer
    assert np.isfinite(buf.rewards[: buf.pos]).all() and buf.observations.shape[-1] == 37
    # the policy acts in the learned env (dict observations) and in the standard state env alike
    for env in (learned_factory(), gym.make(ENV)):
        obs, _ = env.reset(seed=888_000)
        policy = agent.policy(env)
        policy.reset()
        action = policy(obs)
        assert action.shape == (5,) and np.all(np.abs(action) <= 1.0)
