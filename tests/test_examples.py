"""examples/: the CleanRL-style PPO on gymnasium.vector and the TorchRL PPO, each building the env through
its library's own env-creation path and running a few training iterations; the StageGoal wrapper they share."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import stagegym  # noqa: F401
from stagegym.baselines.reference import ExpertAgent
from stagegym.wrappers.stage_goal import StageGoal

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


def test_stage_goal_ends_the_episode_at_the_stage_and_pays_its_progress():
    env = StageGoal(gym.make("stagegym/PushBall-v0", obs_mode="state"), stage=0, bonus=1.0)
    policy = ExpertAgent().policy(env)
    obs, info = env.reset(seed=3)
    policy.reset()
    start = env.unwrapped.stage_shaping(0)
    assert info["goal_reached"] is False and 0.0 <= start < 1.0
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    assert terminated and not truncated and info["goal_reached"] and info["stage"] == 1 and steps < 60
    # shaping telescopes: the return is the stage's progress from its start to 1, plus the bonus
    assert total == pytest.approx(1.0 - start + 1.0, abs=1e-6)
    assert "env_reward" in info
    with pytest.raises(ValueError, match="stages 0 start_pose, 1 push, 2 retract; stage=3"):
        StageGoal(gym.make("stagegym/PushBall-v0"), stage=3)


def test_cleanrl_ppo_trains_on_a_gymnasium_vector_env():
    ppo = _load("ppo_pushball")
    args = ppo.parse_args(["--total-timesteps", "1024", "--num-envs", "2", "--num-steps", "256", "--update-epochs", "2",
                           "--eval-episodes", "2", "--time-limit", "60"])  # fmt: skip
    assert (args.num_envs, args.time_limit, args.stage) == (2, 60, 0)
    torch.manual_seed(args.seed)
    fresh = ppo.Agent(37, 5).state_dict()
    agent, stats = ppo.train(args)
    assert stats["env_steps"] == 1024 and stats["train_episodes"] >= 1024 // 60 - 2
    assert 0.0 <= stats["eval_stage_success"] <= 1.0 and 1 <= stats["eval_mean_steps"] <= 60
    # the observation statistics were learnt from the rollouts (the state has a ~0.1 m workspace scale)
    assert float(agent.obs_count) == pytest.approx(1024, abs=1e-3)
    assert not torch.allclose(agent.obs_mean, torch.zeros(37)) and float(agent.obs_var.min()) >= 0
    changed = [k for k, v in agent.state_dict().items() if k.startswith("actor") and not torch.equal(v, fresh[k])]
    assert changed  # the policy was updated
    assert agent.act(np.zeros(37, np.float32)).shape == (5,)
    with pytest.raises(SystemExit):
        ppo.parse_args(["--no-such-flag", "1"])


@pytest.mark.filterwarnings("ignore:Creating .*WeightUpdater:DeprecationWarning")  # torchrl 0.15 about itself
def test_torchrl_builds_the_env_with_gymenv_and_trains_ppo():
    tr = _load("torchrl_pushball")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = tr.make_env(seed=0, norm_frames=20)
    assert isinstance(env.base_env, GymEnv) and env.base_env._env.spec.id == tr.GOAL_ID  # noqa: SLF001 - TorchRL's own
    check_env_specs(env)
    assert env.action_spec.shape[-1] == 5 and env.observation_spec["observation"].shape[-1] == 37
    td = env.rollout(5)
    assert td["next", "reward"].shape == (5, 1) and td["next", "step_count"][-1].item() == 5
    env.close()
    stats = tr.train(tr.Args(total_frames=400, frames_per_batch=200, epochs=1, minibatch=100, eval_episodes=1))
    assert stats["frames"] == 400 and stats["iterations"] == 2
    assert np.isfinite(stats["final_loss"]) and stats["eval_stage_success"] in (0.0, 1.0)
