"""Imitation baselines (BC, BCO, TCN), the SB3 agent and the demonstration collector."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from stagegym.contracts import Budget
from stagegym.baselines.bc import BCAgent
from stagegym.baselines.bco import BCOAgent, _pairs, collect_interaction
from stagegym.baselines.demos import collect_expert_demos, state_env_factory
from stagegym.baselines.sb3 import SB3Agent, evaluate_stages, policy_for
from stagegym.baselines.tcn import TCNReward, _PixelsAndState, progress_reference, train_tcn

torch.set_num_threads(1)
PUSH = state_env_factory("stagegym/PushBall-v0")


def _random_policy(env):
    rng = np.random.default_rng(0)
    return lambda obs: rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)


def test_demos_are_consistent():
    demos = collect_expert_demos(PUSH, 3, seed=0)
    assert demos.num_episodes == 3 and demos.success.all()
    assert demos.obs.shape == demos.next_obs.shape == (len(demos), 36)
    assert demos.actions.shape == (len(demos), 5) and np.abs(demos.actions).max() <= 1
    starts = np.flatnonzero(demos.t == 0)
    assert starts.tolist() == [0, *np.flatnonzero(np.diff(demos.episode)) + 1]
    # consecutive steps chain: the next observation of a step is the observation of the next one
    same = demos.episode[1:] == demos.episode[:-1]
    np.testing.assert_array_equal(demos.next_obs[:-1][same], demos.obs[1:][same])
    assert demos.progress[starts].max() == 0 and np.isclose(demos.progress[np.r_[starts[1:] - 1, len(demos) - 1]], 1).all()
    assert demos.stage[-1] == 3  # the last step of a successful episode has all stages done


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
    assert bco.dims == 24
    demos = collect_expert_demos(PUSH, 4, seed=77)
    inferred = bco.inverse.predict(_pairs(demos.obs, demos.next_obs, bco.dims))
    # the tool motions of held-out expert steps are recovered far better than by guessing no motion
    assert np.abs(inferred - demos.actions)[:, :4].mean() < 0.5 * np.abs(demos.actions[:, :4]).mean()
    env = PUSH()
    a = bco.policy(env)(env.reset(seed=0)[0])
    assert a.shape == (5,) and np.all(np.abs(a) <= 1)


def test_interaction_collector_resets_between_episodes():
    s, a, s2 = collect_interaction(PUSH, 450, seed=3)
    assert s.shape == s2.shape == (450, 36) and a.shape == (450, 5)
    # PushBall truncates at 200 steps: two resets happened, where s2 and the next s differ a lot
    jumps = np.linalg.norm(s[1:, :7] - s2[:-1, :7], axis=1)
    assert (jumps > 1e-6).sum() == 2


def test_tcn_reward_prefers_expert_to_random():
    demos = collect_expert_demos(lambda: _PixelsAndState(PUSH()), 6, seed=0, pixels=True)
    encoder, losses = train_tcn(demos, iters=120, seed=0)
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    reference = progress_reference(encoder, demos)
    horizon = int(np.bincount(demos.episode).mean())

    def mean_reward(act_expert: bool) -> float:
        env = TCNReward(PUSH(), encoder, reference, horizon)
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
    agent = SB3Agent("ppo", eval_freq=128, eval_episodes=1, algo_kwargs={"n_steps": 64, "n_epochs": 1})
    agent.learn(PUSH, budget=Budget(env_steps=256), seed=0, log_dir=tmp_path)
    assert agent.stats["train_steps"] == 256
    assert [c["env_steps"] for c in agent.curve] == [128, 256]
    assert all(len(c["stage_success"]) == 3 for c in agent.curve)
    assert (tmp_path / "ppo" / "progress.csv").read_text().count("eval/stage_0_success") == 1
    env = PUSH()
    assert agent.policy(env)(env.reset(seed=0)[0]).shape == (5,)
