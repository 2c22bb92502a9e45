"""Demo-seeded SB3 agents: the expert's transitions in the replay buffer, the warm starts, the normaliser."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3")

import stagegym  # noqa: E402,F401
from stagegym.baselines.sb3_demos import (  # noqa: E402
    Demos,
    ScaleReward,
    add_demos,
    bc_warm_start,
    normalizer_policy_kwargs,
    play_expert,
)

torch.set_num_threads(1)


def _env(limit: int = 200, scale: float = 1.0) -> gym.Env:
    return ScaleReward(gym.make("stagegym/PushBall-v0", reward_type="dense", max_episode_steps=limit), scale)


@pytest.fixture(scope="module")
def demos():
    return play_expert(_env(), 2, noise=0.1, seed=0)


def test_play_expert_records_whole_episodes_with_the_runs_reward(demos):
    assert demos.episodes == 2 and demos.successes == 2
    n = len(demos)
    assert demos.obs.shape == demos.next_obs.shape == (n, 37) and demos.actions.shape == (n, 5)
    assert np.abs(demos.actions).max() <= 1.0
    # successful episodes end with a termination, one per episode, and each next_obs is the following obs
    ends = np.flatnonzero(demos.terminated)
    assert len(ends) == 2 and ends[-1] == n - 1 and not demos.truncated.any()
    inner = np.setdiff1d(np.arange(n - 1), ends)
    np.testing.assert_array_equal(demos.next_obs[inner], demos.obs[inner + 1])
    # dense reward: the return of an episode is the change of potential, close to 1 for a success
    first = demos.rewards[: ends[0] + 1].sum()
    assert 0.8 < first <= 1.0
    scaled = play_expert(_env(scale=10.0), 1, noise=0.1, seed=0)
    np.testing.assert_allclose(scaled.rewards, 10.0 * demos.rewards[: len(scaled)], rtol=1e-5, atol=1e-6)


def test_time_limit_marks_truncation_not_termination():
    cut = play_expert(_env(limit=20), 1, noise=0.1, seed=0)  # the expert needs ~40 steps
    assert len(cut) == 20 and cut.truncated[-1] and not cut.terminated.any() and cut.successes == 0


def test_demos_land_in_the_replay_buffer(demos):
    model = sb3.TD3("MlpPolicy", _env(), buffer_size=500, learning_starts=0, seed=0, device="cpu")
    add_demos(model.replay_buffer, demos)
    buf, n = model.replay_buffer, len(demos)
    assert buf.pos == n and not buf.full
    np.testing.assert_array_equal(buf.observations[:n, 0], demos.obs)
    np.testing.assert_array_equal(buf.next_observations[:n, 0], demos.next_obs)
    np.testing.assert_array_equal(buf.actions[:n, 0], demos.actions)
    np.testing.assert_allclose(buf.rewards[:n, 0], demos.rewards)
    np.testing.assert_array_equal(buf.dones[:n, 0].astype(bool), demos.terminated | demos.truncated)
    assert not buf.timeouts[:n].any()
    cut = play_expert(_env(limit=20), 1, noise=0.1, seed=0)
    add_demos(buf, cut)
    assert buf.pos == n + 20 and buf.timeouts[n + 19, 0] and buf.dones[n + 19, 0]  # bootstrapped through


def _rows(d: Demos, keep: np.ndarray) -> Demos:
    return Demos(d.obs[keep], d.next_obs[keep], d.actions[keep], d.rewards[keep], d.terminated[keep], d.truncated[keep])


def test_bc_warm_start_reproduces_the_expert():
    """After the warm start the actor's actions are far closer to the expert's than before, on the steps
    it was cloned from and on held-out steps of the same episodes, where it also beats the best constant
    guess (the mean action)."""
    demos = play_expert(_env(), 4, noise=0.1, seed=0)
    held = np.random.default_rng(0).random(len(demos)) < 0.2
    train, test = _rows(demos, ~held), _rows(demos, held)
    chance = float(((test.actions - train.actions.mean(axis=0)) ** 2).mean())
    for algo in ("TD3", "SAC"):
        model = getattr(sb3, algo)("MlpPolicy", _env(), buffer_size=100, seed=0, device="cpu", policy_kwargs=normalizer_policy_kwargs(train))

        def mse(d: Demos) -> float:
            act, _ = model.predict(d.obs, deterministic=True)
            return float(((act - d.actions) ** 2).mean())

        before_train, before_test = mse(train), mse(test)
        losses = bc_warm_start(model, train, steps=600, seed=0)
        assert losses[-1] < 0.2 * losses[0], algo
        assert mse(train) < 0.1 * before_train, algo
        assert mse(test) < 0.3 * before_test and mse(test) < 0.5 * chance, (algo, mse(test), before_test, chance)
        if algo == "SAC":  # exploration noise pulled down towards std=0.1, not left at ~1
            _, log_std, _ = model.actor.get_action_dist_params(torch.as_tensor(train.obs))
            assert float(log_std.exp().mean().detach()) < 0.6


def test_normalizer_standardises_by_the_demos(demos):
    kwargs = normalizer_policy_kwargs(demos, floor=5e-3, clip=10.0)
    space = gym.spaces.Box(-np.inf, np.inf, (37,), np.float32)
    net = kwargs["features_extractor_class"](space, **kwargs["features_extractor_kwargs"])
    feats = net(torch.as_tensor(demos.obs)).numpy()
    np.testing.assert_allclose(feats.mean(axis=0), 0.0, atol=1e-3)
    wide = demos.obs.std(axis=0) > 5e-3  # terms that vary more than the floor come out with unit spread
    np.testing.assert_allclose(feats[:, wide].std(axis=0), 1.0, atol=1e-3)
    far = net(torch.full((1, 37), 1e6)).numpy()
    assert far.max() == 10.0  # clipped
    with pytest.raises(ValueError, match="mean/std need 37"):
        kwargs["features_extractor_class"](space, mean=[0.0], std=[1.0])


def test_td3_demos_agent_is_registered_and_seeds_its_buffer():
    from stagegym.bench.agents import load_agent_class
    from stagegym.baselines.sb3_demos import TD3DemosAgent
    from stagegym.contracts import Budget

    assert load_agent_class("td3-demos") is TD3DemosAgent
    agent = TD3DemosAgent(demos=5, bc_steps=200, actor_start=100)
    agent.learn(
        lambda: gym.make("stagegym/PushBall-v0", reward_type="dense"),
        budget=Budget(env_steps=300, wall_time_s=600, extras={"demos": 2}),  # the grid's demo budget wins
        seed=0,
    )
    demos, buf = agent.demo_data, agent.model.replay_buffer
    assert demos.episodes == 2 and agent.stats["demos"] == 2 and agent.stats["demo_steps"] == len(demos)
    assert agent.stats["train_steps"] == 300
    # the demonstrations come first and are still there after training (the buffer never wrapped)
    assert buf.pos == len(demos) + 300 and not buf.full
    np.testing.assert_array_equal(buf.observations[: len(demos), 0], demos.obs)
    # rewards in the buffer are the run's reward times the agent's scale
    np.testing.assert_allclose(buf.rewards[: len(demos), 0], demos.rewards)
    ref = play_expert(_env(limit=150), 2, noise=0.1, seed=100_000)
    np.testing.assert_allclose(demos.rewards, 100.0 * ref.rewards, rtol=1e-4, atol=1e-5)
    env = gym.make("stagegym/PushBall-v0", reward_type="dense")
    obs, _ = env.reset(seed=1)
    policy = agent.policy(env)
    policy.reset()
    action = policy(obs)
    assert action.shape == (5,) and np.all(np.abs(action) <= 1.0)
    with pytest.raises(ValueError, match="demos must be >= 1"):
        TD3DemosAgent(demos=0)
