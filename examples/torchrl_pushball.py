"""Push a Ball under TorchRL: the env built by TorchRL's own ``GymEnv``, trained with TorchRL's PPO pieces.

    python examples/torchrl_pushball.py --total-frames 50000
    python examples/torchrl_pushball.py --help

The same goal as ``examples/ppo_pushball.py`` (stage 0 of Push a Ball as an episode of its own,
:class:`stagegym.wrappers.stage_goal.StageGoal`), registered under its own Gymnasium id so that TorchRL
makes it by name like any Gymnasium env: ``GymEnv("stagegym/PushBallStartPose-v0")``. Then the TorchRL PPO
tutorial's recipe: observation normalisation from the env's own statistics (``ObservationNorm``), a
Tanh-Normal actor and a value net, a ``Collector`` (single process), GAE, ``ClipPPOLoss``. The last line is JSON.

Why TorchRL and not RLlib: ``pip install --dry-run 'ray[rllib]'`` resolves to gymnasium 1.2.2 (RLlib pins
it), which would downgrade the gymnasium 1.4 stagegym is built on; ``pip install --dry-run torchrl``
adds torchrl 0.15.0, tensordict 0.15.7 and two small packages, and accepts the CPU torch 2.13 already here.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, fields

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data.replay_buffers import ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.data.replay_buffers.storages import LazyTensorStorage
from torchrl.envs import Compose, DoubleToFloat, GymEnv, ObservationNorm, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import stagegym  # noqa: F401 - registers the stagegym/ env ids
from stagegym.wrappers.stage_goal import StageGoal

GOAL_ID = "stagegym/PushBallStartPose-v0"


def make_goal_env(**kwargs) -> gym.Env:
    """Stage 0 of Push a Ball as a task of its own (the entry point of :data:`GOAL_ID`)."""
    return StageGoal(gym.make("stagegym/PushBall-v0", obs_mode="state", **kwargs), stage=0)


if GOAL_ID not in gym.registry:
    gym.register(GOAL_ID, entry_point=make_goal_env, max_episode_steps=100)


@dataclass
class Args:
    total_frames: int = 50_000
    frames_per_batch: int = 1000
    epochs: int = 10
    minibatch: int = 250
    lr: float = 3e-4
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    hidden: int = 64
    seed: int = 1
    eval_episodes: int = 20
    eval_seed: int = 900_000
    threads: int = 1


def make_env(seed: int | None = None, norm_frames: int = 200) -> TransformedEnv:
    """The goal env through TorchRL's ``GymEnv``, with float observations, step count, episode return and
    observation normalisation initialised from ``norm_frames`` random-action frames."""
    env = TransformedEnv(
        GymEnv(GOAL_ID),
        Compose(ObservationNorm(in_keys=["observation"]), DoubleToFloat(), StepCounter(), RewardSum()),
    )
    if seed is not None:
        env.set_seed(seed)
    env.transform[0].init_stats(num_iter=norm_frames, reduce_dim=0, cat_dim=0)
    return env


def make_modules(env: TransformedEnv, hidden: int) -> tuple[ProbabilisticActor, ValueOperator]:
    act_dim = env.action_spec.shape[-1]

    def mlp(out: int) -> nn.Sequential:
        return nn.Sequential(nn.LazyLinear(hidden), nn.Tanh(), nn.LazyLinear(hidden), nn.Tanh(), nn.LazyLinear(out))

    policy = TensorDictModule(nn.Sequential(mlp(2 * act_dim), NormalParamExtractor()), in_keys=["observation"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(
        policy, spec=env.action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high}, return_log_prob=True,
    )  # fmt: skip
    value = ValueOperator(mlp(1), in_keys=["observation"])
    with torch.no_grad():  # materialise the lazy layers
        td = env.reset()
        actor(td)
        value(td)
    return actor, value


def evaluate(env: TransformedEnv, actor: ProbabilisticActor, episodes: int, seed: int) -> float:
    """Fraction of held-out episodes in which the deterministic policy completes the stage."""
    reached = []
    for i in range(episodes):
        env.set_seed(seed + i)
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            td = env.rollout(100, actor)
        # StageGoal terminates exactly when the stage is done; a time-limit end is a truncation
        reached.append(bool(td["next", "terminated"].any()))
    return float(np.mean(reached))


def train(args: Args) -> dict[str, float]:
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    env = make_env(args.seed)
    actor, value = make_modules(env, args.hidden)
    collector = Collector(env, actor, frames_per_batch=args.frames_per_batch, total_frames=args.total_frames, auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(args.frames_per_batch), sampler=SamplerWithoutReplacement())
    advantage = GAE(gamma=args.gamma, lmbda=args.lmbda, value_network=value, average_gae=True)
    loss_module = ClipPPOLoss(actor_network=actor, critic_network=value, clip_epsilon=args.clip_epsilon, entropy_coeff=0.0)
    optim = torch.optim.Adam(loss_module.parameters(), args.lr)
    start, frames, losses, returns = time.time(), 0, [], []
    for i, data in enumerate(collector):
        for _ in range(args.epochs):
            advantage(data)
            buffer.extend(data.reshape(-1))
            for _ in range(args.frames_per_batch // args.minibatch):
                sub = buffer.sample(args.minibatch)
                out = loss_module(sub)
                loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                loss.backward()
                nn.utils.clip_grad_norm_(loss_module.parameters(), 1.0)
                optim.step()
                optim.zero_grad()
                losses.append(float(loss.detach()))
        frames += data.numel()
        done = data["next", "done"].squeeze(-1)
        if done.any():
            returns.append(float(data["next", "episode_reward"][done].mean()))
        print(f"iter {i + 1} frames {frames} SPS {int(frames / (time.time() - start))} loss {losses[-1]:.4f} "
              f"episode return {returns[-1] if returns else float('nan'):.3f}", flush=True)  # fmt: skip
    collector.shutdown()
    seconds = time.time() - start
    success = evaluate(env, actor, args.eval_episodes, args.eval_seed) if args.eval_episodes else float("nan")
    env.close()
    return {"frames": float(frames), "iterations": float(i + 1), "train_seconds": seconds, "steps_per_second": frames / seconds,
            "final_loss": losses[-1], "last_return": returns[-1] if returns else float("nan"), "eval_stage_success": success}  # fmt: skip


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        parser.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default, help=f"(default: {f.default})")
    return Args(**vars(parser.parse_args(argv)))


if __name__ == "__main__":
    run_args = parse_args()
    print(json.dumps({"args": asdict(run_args), **train(run_args)}))
