"""The reward-plugin registry and the env-reward plugins."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from stagegym.wrappers import LearnedReward, RewardModel, RewardOutput, available_rewards, make_reward


def test_builtins_are_registered_as_entry_points():
    assert {"sparse", "dense"} <= set(available_rewards())


def test_unknown_reward_lists_the_registered_ones():
    with pytest.raises(KeyError, match=r"unknown reward 'nope'; registered: .*dense, sparse"):
        make_reward("nope", gym.make("stagegym/PushBall-v0"))


@pytest.mark.parametrize("kind", ["sparse", "dense"])
def test_env_reward_plugins_match_the_env_reward(kind):
    """The plugin computes the env's own reward from its info, whatever reward_type the env has."""
    plain = gym.make("stagegym/PushBall-v0", reward_type=kind)
    wrapped = make_reward(kind, gym.make("stagegym/PushBall-v0", reward_type="sparse" if kind == "dense" else "dense"))
    o1, _ = plain.reset(seed=1)
    o2, info0 = wrapped.reset(seed=1)
    expert1, expert2 = plain.unwrapped.expert(seed=1), wrapped.unwrapped.expert(seed=1)
    total = 0.0
    for _ in range(200):
        o1, r1, t1, tr1, _ = plain.step(expert1.act(o1))
        o2, r2, t2, tr2, info = wrapped.step(expert2.act(o2))
        assert r1 == pytest.approx(r2, abs=1e-12)
        assert "env_reward" in info
        total += r2
        if t1 or tr1:
            break
    assert t1 and t2
    assert total == pytest.approx(3.0 if kind == "sparse" else 1.0 - info0["potential"], abs=1e-9)


class _HeightReward(RewardModel):
    """A toy model for testing the wrapper: reward = -distance of the tool to a fixed point."""

    name = "height"
    obs_keys = ("state",)

    def fit(self, dataset):
        return self

    def score(self, observations, state):
        tool = np.asarray(observations["state"])[:, 15:18]
        d = np.linalg.norm(tool - np.array([0.35, 0.0, 0.1]), axis=1)
        return RewardOutput(reward=-d, stage=(d < 0.05).astype(int), extras={"dist": d}), state

    def save(self, path):
        raise AssertionError("not used")

    @classmethod
    def load(cls, path):
        raise AssertionError("not used")


def test_learned_reward_wrapper_moves_env_reward_to_info_and_reads_obs_only():
    env = LearnedReward(gym.make("stagegym/PushBall-v0"), _HeightReward())
    obs, _ = env.reset(seed=0)
    obs, reward, _, _, info = env.step(np.zeros(5, dtype=np.float32))
    tool = obs[15:18]
    assert reward == pytest.approx(-np.linalg.norm(tool - [0.35, 0.0, 0.1]))
    assert info["env_reward"] == 0.0 and info["reward_stage"] in (0, 1)
    assert info["reward_dist"] == pytest.approx(-reward)
