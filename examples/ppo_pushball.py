"""CleanRL-style single-file PPO (continuous actions) on ``gymnasium.vector``, learning one stage of Push a Ball.

    python examples/ppo_pushball.py --total-timesteps 100000
    python examples/ppo_pushball.py --help

Follows CleanRL's ``ppo_continuous_action.py`` (Huang et al., "The 37 implementation details of PPO"):
orthogonal init, GAE, clipped surrogate and value loss, advantage normalisation, gradient clipping, a
learning-rate anneal, reward normalisation by the vector wrapper. Two changes, both for a stagegym env:
observations are standardised inside the agent (running mean/std buffers saved with it, so evaluation
needs no wrapper state), and the goal is one stage (:class:`stagegym.wrappers.stage_goal.StageGoal`: the
episode ends when the stage is done; reward = that stage's shaping progress + 1 on completion), since no
RL agent learns the whole task from scratch on a CPU budget (``benchmarks/rl_pushball``).

At the end the deterministic policy (the Gaussian's mean) is judged on ``eval_episodes`` held-out seeds;
the last line is JSON with the measured numbers (steps/s is logged every iteration, as CleanRL does).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Normal

import stagegym  # noqa: F401 - registers the stagegym/ env ids
from stagegym.wrappers.stage_goal import StageGoal


@dataclass
class Args:
    env_id: str = "stagegym/PushBall-v0"
    """the stagegym env"""
    stage: int = 0
    """the stage to learn (0: start_pose, reach the pose behind the ball with the jaws closed)"""
    time_limit: int = 100
    """steps per training and evaluation episode (the env's own limit is 200)"""
    seed: int = 1
    """seed of torch, numpy and the training episodes"""
    total_timesteps: int = 100_000
    """env steps in all"""
    num_envs: int = 4
    """parallel envs (a SyncVectorEnv: on 2 cores subprocesses are slower)"""
    num_steps: int = 256
    """steps per env per rollout"""
    learning_rate: float = 3e-4
    """Adam learning rate, annealed linearly to 0"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    num_minibatches: int = 8
    """minibatches per epoch"""
    update_epochs: int = 10
    """epochs per rollout"""
    clip_coef: float = 0.2
    """surrogate clipping"""
    ent_coef: float = 0.0
    """entropy bonus"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    eval_episodes: int = 20
    """held-out evaluation episodes"""
    eval_seed: int = 900_000
    """first seed of the evaluation episodes (far from the training seeds)"""
    threads: int = 1
    """torch CPU threads"""
    save: str = ""
    """write the trained agent's state dict here (empty: do not)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """The dataclass's fields as ``--flag-name`` options, with the docstrings under them as help (CleanRL uses tyro)."""
    import ast
    import inspect

    docs: dict[str, str] = {}
    body = ast.parse(inspect.getsource(Args)).body[0].body  # type: ignore[attr-defined]
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = str(nxt.value.value)  # type: ignore[union-attr]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Args):
        parser.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default, help=f"{docs.get(f.name, '')} (default: {f.default})")
    return Args(**vars(parser.parse_args(argv)))


def make_env(args: Args) -> gym.Env:
    env = gym.make(args.env_id, obs_mode="state", max_episode_steps=args.time_limit)
    env = StageGoal(env, stage=args.stage)
    return gym.wrappers.ClipAction(env)


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """Separate actor and critic MLPs (64-64 tanh) over standardised observations, state-independent log std."""

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_var", torch.ones(obs_dim))
        self.register_buffer("obs_count", torch.tensor(1e-4))
        self.critic = nn.Sequential(layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)), nn.Tanh(), layer_init(nn.Linear(64, 1), 1.0))
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)), nn.Tanh(), layer_init(nn.Linear(64, act_dim), 0.01)
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def update_norm(self, obs: torch.Tensor) -> None:
        """Welford merge of a batch into the running mean/variance (what NormalizeObservation does)."""
        mean, var, n = obs.mean(0), obs.var(0, unbiased=False), obs.shape[0]
        delta, total = mean - self.obs_mean, self.obs_count + n
        self.obs_mean += delta * n / total
        self.obs_var = (self.obs_var * self.obs_count + var * n + delta**2 * self.obs_count * n / total) / total
        self.obs_count = total

    def norm(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.clamp((obs - self.obs_mean) / torch.sqrt(self.obs_var + 1e-8), -10, 10)

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(self.norm(x))

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        x = self.norm(x)
        mean = self.actor_mean(x)
        probs = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action (the mean) for one observation: what evaluation plays."""
        with torch.no_grad():
            return self.actor_mean(self.norm(torch.as_tensor(obs, dtype=torch.float32)[None]))[0].clamp(-1, 1).numpy()


def evaluate(agent: Agent, args: Args) -> dict[str, float]:
    """Stage success of the deterministic policy on held-out seeds, and the mean steps it took."""
    env = make_env(args)
    reached, steps = [], []
    for i in range(args.eval_episodes):
        obs, _ = env.reset(seed=args.eval_seed + i)
        for t in range(args.time_limit):
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            if terminated or truncated:
                break
        reached.append(bool(info["goal_reached"]))
        steps.append(t + 1)
    env.close()
    return {"eval_stage_success": float(np.mean(reached)), "eval_mean_steps": float(np.mean(steps))}


def train(args: Args) -> tuple[Agent, dict[str, float]]:
    """PPO as in CleanRL; returns the agent and the run's numbers (also printed)."""
    torch.set_num_threads(args.threads)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    envs = gym.vector.SyncVectorEnv(
        [lambda: make_env(args) for _ in range(args.num_envs)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    envs = gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)
    obs_dim, act_dim = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    agent = Agent(obs_dim, act_dim)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    batch_size = args.num_envs * args.num_steps
    minibatch_size = batch_size // args.num_minibatches
    iterations = max(args.total_timesteps // batch_size, 1)

    obs = torch.zeros((args.num_steps, args.num_envs, obs_dim))
    actions = torch.zeros((args.num_steps, args.num_envs, act_dim))
    logprobs, rewards, dones, values = (torch.zeros((args.num_steps, args.num_envs)) for _ in range(4))
    global_step, start = 0, time.time()
    next_obs_np, _ = envs.reset(seed=[args.seed * 10_000 + i for i in range(args.num_envs)])
    next_obs, next_done = torch.as_tensor(next_obs_np, dtype=torch.float32), torch.zeros(args.num_envs)
    finished: list[bool] = []
    for iteration in range(1, iterations + 1):
        for group in optimizer.param_groups:
            group["lr"] = (1.0 - (iteration - 1.0) / iterations) * args.learning_rate
        for step in range(args.num_steps):
            global_step += args.num_envs
            obs[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
            values[step], actions[step], logprobs[step] = value.flatten(), action, logprob
            next_obs_np, reward, terminations, truncations, infos = envs.step(action.numpy())
            # SAME_STEP autoreset: the returned observation of a finished env is already the next episode's
            # first; bootstrapping a truncated episode would need infos["final_obs"] (CleanRL ignores it too)
            rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
            next_obs = torch.as_tensor(next_obs_np, dtype=torch.float32)
            next_done = torch.as_tensor(np.logical_or(terminations, truncations), dtype=torch.float32)
            if "final_info" in infos:
                mask = infos["final_info"].get("_goal_reached", np.zeros(args.num_envs, bool))
                finished += [bool(x) for x in np.asarray(infos["final_info"]["goal_reached"])[mask]]
        agent.update_norm(obs.reshape(-1, obs_dim))

        with torch.no_grad():  # GAE
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards)
            lastgaelam = 0
            for t in reversed(range(args.num_steps)):
                nextnonterminal = 1.0 - (next_done if t == args.num_steps - 1 else dones[t + 1])
                nextvalues = next_value if t == args.num_steps - 1 else values[t + 1]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
            returns = advantages + values

        b_obs, b_actions = obs.reshape(-1, obs_dim), actions.reshape(-1, act_dim)
        b_logprobs, b_advantages, b_returns, b_values = logprobs.reshape(-1), advantages.reshape(-1), returns.reshape(-1), values.reshape(-1)
        b_inds = np.arange(batch_size)
        for _ in range(args.update_epochs):
            np.random.shuffle(b_inds)
            for lo in range(0, batch_size, minibatch_size):
                mb = b_inds[lo : lo + minibatch_size]
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                ratio = (newlogprob - b_logprobs[mb]).exp()
                adv = b_advantages[mb]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)).mean()
                newvalue = newvalue.view(-1)
                v_clipped = b_values[mb] + torch.clamp(newvalue - b_values[mb], -args.clip_coef, args.clip_coef)
                v_loss = 0.5 * torch.max((newvalue - b_returns[mb]) ** 2, (v_clipped - b_returns[mb]) ** 2).mean()
                loss = pg_loss - args.ent_coef * entropy.mean() + v_loss * args.vf_coef
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
        recent = finished[-50:]
        rate = f"{np.mean(recent):.2f}" if recent else "-"
        print(f"iter {iteration}/{iterations} step {global_step} SPS {int(global_step / (time.time() - start))} "
              f"stage reached (last {len(recent)} train episodes) {rate} v_loss {v_loss.item():.4f}", flush=True)  # fmt: skip
    envs.close()
    seconds = time.time() - start
    stats = {"env_steps": float(global_step), "train_seconds": seconds, "steps_per_second": global_step / seconds,
             "train_stage_success_last50": float(np.mean(finished[-50:])) if finished else 0.0,
             "train_episodes": float(len(finished)), **evaluate(agent, args)}  # fmt: skip
    if args.save:
        Path(args.save).parent.mkdir(parents=True, exist_ok=True)
        torch.save(agent.state_dict(), args.save)
    return agent, stats


if __name__ == "__main__":
    run_args = parse_args()
    _, result = train(run_args)
    print(json.dumps({"args": dataclasses.asdict(run_args), **result}))
