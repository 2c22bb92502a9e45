"""Reward plugins that replace an env's reward with one learned from demonstrations (``stagegym.wrappers``).

``make_reward(name, env, **kwargs)`` builds any plugin registered in the ``stagegym.rewards``
entry-point group; ``available_rewards()`` lists them.
"""

from stagegym.wrappers.base import (
    EnvReward,
    LearnedReward,
    RewardModel,
    RewardOutput,
    available_rewards,
    make_reward,
)

__all__ = ["EnvReward", "LearnedReward", "RewardModel", "RewardOutput", "available_rewards", "make_reward"]
