"""Imitation baselines (BC, BCO, TCN), the SB3 agents and the demonstrations they record."""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from stagegym.baselines.bc import BCAgent, expert_transitions
from stagegym.baselines.bco import BCOAgent, _pairs, collect_interaction
from stagegym.baselines.sb3 import A2CAgent, DDPGAgent, PPOAgent, SACAgent, SB3Agent, TD3Agent, evaluate_stages, policy_for
from stagegym.baselines.tcn import TCNAgent
from stagegym.contracts import Agent, Budget, Policy
from stagegym.envs.abb.push_ball import PushBallEnv
from stagegym.data import record_rollouts
from stagegym.wrappers.base import LearnedReward
from stagegym.wrappers.tcn import TCNRewardConfig, TCNRewardModel

torch.set_num_threads(1)
# the "module:" prefix makes a fresh subprocess import stagegym, so the factory works for subproc vec envs too
PUSH = partial(gym.make, "stagegym:stagegym/PushBall-v0")


def _random_policy(env):
    rng = np.random.default_rng(0)
    return lambda obs: rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)


def test_demos_are_consistent():
    data = record_rollouts(PUSH, 3, seed=0, noise=0.1, pixels=False)
    assert len(data) == 3 and all(ep.success and ep.is_expert for ep in data)
    assert all(ep.stage[-1] == 3 for ep in data)  # the last frame of a successful episode has all stages done
    demos = expert_transitions(PUSH, 3, seed=0, noise=0.1)
    assert demos.obs.shape == demos.next_obs.shape == (len(demos), 37)
    assert demos.actions.shape == (len(demos), 5) and np.abs(demos.actions).max() <= 1
    assert len(demos) == sum(ep.num_steps for ep in data)
    starts = np.flatnonzero(demos.t == 0)
    assert starts.tolist() == [0, *np.flatnonzero(np.diff(demos.episode)) + 1]
    # consecutive steps chain: the next observation of a step is the observation of the next one
    same = demos.episode[1:] == demos.episode[:-1]
    np.testing.assert_array_equal(demos.next_obs[:-1][same], demos.obs[1:][same])


def test_bc_beats_random_on_the_first_stage():
    env = PUSH()
    bc = BCAgent(episodes=20, epochs=60)
    bc.learn(PUSH, budget=Budget(), seed=0)
    assert bc.losses[-1] < 0.5 * bc.losses[0]
    ours = evaluate_stages(env, bc.policy(env), 8, seed=321)
    rand = evaluate_stages(env, _random_policy(env), 8, seed=321)
    assert ours["stage_success"][0] >= 0.5
    assert ours["stage_success"][0] > rand["stage_success"][0]
    assert ours["return"] > rand["return"]


def test_bco_inverse_model_recovers_hidden_actions():
    bco = BCOAgent(episodes=8, rounds=1, epochs=40)
    bco.learn(PUSH, budget=Budget(env_steps=3000), seed=0)
    assert bco.dims == PushBallEnv.proprio_dim == 25  # the arm's own terms: the actions move them
    demos = expert_transitions(PUSH, 4, seed=77, noise=0.1)
    inferred = bco.inverse.predict(_pairs(demos.obs, demos.next_obs, bco.dims))
    # the tool motions of held-out expert steps are recovered far better than by guessing no motion
    assert np.abs(inferred - demos.actions)[:, :4].mean() < 0.5 * np.abs(demos.actions[:, :4]).mean()
    env = PUSH()
    a = bco.policy(env)(env.reset(seed=0)[0])
    assert a.shape == (5,) and np.all(np.abs(a) <= 1)


def test_interaction_collector_resets_between_episodes():
    s, a, s2 = collect_interaction(PUSH, 450, seed=3)
    assert s.shape == s2.shape == (450, 37) and a.shape == (450, 5)
    # PushBall truncates at 200 steps: two resets happened, where s2 and the next s differ a lot
    jumps = np.linalg.norm(s[1:, :7] - s2[:-1, :7], axis=1)
    assert (jumps > 1e-6).sum() == 2


def test_tcn_reward_prefers_expert_to_random():
    # demonstrations recorded from a state env: their frames come from the observation camera
    demos = record_rollouts(PUSH, 6, seed=0, noise=0.1, pixels=True)
    model = TCNRewardModel(TCNRewardConfig(steps=120, seed=0)).fit(demos)
    losses = model.losses
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    horizon = model.horizon

    def mean_reward(act_expert: bool) -> float:
        env = LearnedReward(PUSH(), model)
        obs, _ = env.reset(seed=4242)
        expert = env.unwrapped.expert(seed=4242)
        rng = np.random.default_rng(0)
        total = []
        for _ in range(horizon):
            act = expert.act(obs) if act_expert else rng.uniform(-1, 1, 5)
            obs, r, term, trunc, info = env.step(act)
            assert "env_reward" in info
            total.append(r)
            if term or trunc:
                break
        return float(np.mean(total))

    assert mean_reward(True) > mean_reward(False) + 0.1


def test_policy_for_each_observation_mode():
    assert policy_for(gym.make("stagegym/PushBall-v0").observation_space) == "MlpPolicy"
    assert policy_for(gym.make("stagegym/PushBall-v0", obs_mode="pixels").observation_space) == "CnnPolicy"
    assert policy_for(gym.make("stagegym/PushBall-v0", obs_mode="pixels+state").observation_space) == "MultiInputPolicy"
    with pytest.raises(ValueError, match="no SB3 policy fits"):
        policy_for(spaces.Discrete(3))
    with pytest.raises(ValueError, match="unknown SB3 algorithm 'dqn2'"):
        SB3Agent("dqn2")


def test_sb3_agent_learns_and_records_stage_curve(tmp_path):
    agent = PPOAgent(eval_freq=128, eval_episodes=1, algo_kwargs={"n_steps": 64, "n_epochs": 1})
    agent.learn(PUSH, budget=Budget(env_steps=256), seed=0, log_dir=tmp_path)
    assert agent.stats["train_steps"] == 256
    assert [c["env_steps"] for c in agent.curve] == [128, 256]
    for point in agent.curve:  # the contract's curve: flat floats, per-stage rates included
        assert {"env_steps", "success", "return", "stage_0_success", "stage_1_success", "stage_2_success"} <= set(point)
        assert all(isinstance(v, float) for v in point.values())
        assert 0.0 <= point["success"] <= min(point[f"stage_{k}_success"] for k in range(3)) <= 1.0
    assert (tmp_path / "ppo" / "progress.csv").read_text().count("eval/stage_0_success") == 1
    env = PUSH()
    policy = agent.policy(env)
    assert isinstance(policy, Policy)
    obs, _ = env.reset(seed=0)
    policy.reset()
    assert policy(obs).shape == (5,)


@pytest.mark.parametrize(
    ("cls", "algo"), [(PPOAgent, "ppo"), (SACAgent, "sac"), (TD3Agent, "td3"), (A2CAgent, "a2c"), (DDPGAgent, "ddpg")]
)
def test_sb3_agent_classes_fix_their_algorithm(cls, algo):
    agent = cls(eval_freq=0)
    assert isinstance(agent, SB3Agent) and agent.algo == algo and agent.name == cls.name == algo
    assert cls.cost == 2 and cls.doc.startswith("Stable-Baselines3 ")
    with pytest.raises(TypeError):
        cls(algo="ppo" if algo != "ppo" else "sac")


@pytest.mark.parametrize("cls", [BCAgent, BCOAgent, TCNAgent])
def test_imitation_agents_describe_themselves(cls):
    assert issubclass(cls, Agent) and cls.name and cls.doc and cls.cost >= 1


def test_imitation_policies_have_reset():
    bc = BCAgent(episodes=2, epochs=2)
    bc.learn(PUSH, budget=Budget(), seed=0)
    env = PUSH()
    policy = bc.policy(env)
    assert isinstance(policy, Policy)
    obs, _ = env.reset(seed=0)
    policy.reset()
    assert policy(obs).shape == (5,)


def test_tcn_agent_trains_ppo_on_the_tcn_plugin(tmp_path):
    agent = TCNAgent(episodes=2, iters=5, ppo_kwargs={"n_steps": 64, "n_epochs": 1})
    agent.learn(PUSH, budget=Budget(env_steps=64), seed=0, log_dir=tmp_path)
    assert agent.stats["train_steps"] == 64 and np.isfinite(agent.stats["tcn_final_loss"])
    # the saved model is the plugin's file and scores like the agent's own model
    loaded = TCNRewardModel.load(tmp_path / "tcn_reward.zip")
    frames = np.zeros((2, 64, 64, 3), np.uint8)
    state = {"t": np.array([0, 30])}
    assert np.array_equal(loaded.score({"pixels": frames}, state)[0].reward, agent.reward_model.score({"pixels": frames}, state)[0].reward)
