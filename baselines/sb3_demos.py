"""SB3 agents seeded with the scripted expert's demonstrations (and the pieces they are built from).

Plain SAC / TD3 / PPO on Push a Ball's dense reward learn nothing in a CPU budget (0 % after 25 min):
the ball has to be approached from behind, within 1.2 cm of a pose on the ball-target line, before
pushing pays anything, and random exploration knocks it away first. What works
(``benchmarks/rl_pushball``: 42 % for behaviour cloning alone -> 76 % after 25 min of RL, 50 fresh
seeds) is :class:`TD3DemosAgent`:

1. the expert plays ``demos`` episodes in the run's own env (:func:`play_expert`: the rewards are the
   run's reward, learned or the simulator's, scaled), and every transition goes into the replay buffer
   for good (:func:`add_demos`; the buffer is sized so they are never overwritten);
2. observations are standardised by the demonstrations' statistics (:func:`normalizer_policy_kwargs`,
   fixed buffers inside the networks; cloning alone goes from 25 % to 50 % on 20 demos with it);
3. the actor is cloned from the demonstrations (:func:`bc_warm_start`);
4. :class:`DemoTD3` trains the critic alone for ``actor_start``
   steps, then the actor on TD3's Q term (normalised as in TD3+BC) plus a squared error to the
   demonstrations' actions and to the frozen clone's actions on every replayed state. Without that
   anchor the actor forgets the clone within 2,500 steps, whatever the Q weight: Adam moves it wherever
   no demonstration holds it.

Rewards are scaled (``reward_scale``): the dense return of a whole episode is at most 1. The
critic / value warm starts (:func:`critic_warm_start`, :func:`value_warm_start`) are what the search
script tried for SAC and PPO; neither made those learn.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import TD3
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import polyak_update

from stagegym.baselines.sb3 import SB3Agent, SB3Policy, _callbacks, policy_for
from stagegym.contracts import Budget, EnvFactory, Policy


class StateObservation(gym.ObservationWrapper):
    """The ``state`` part of a ``pixels+state`` observation, for an agent that acts on states while the
    reward inside reads pixels (a learned visual reward: put this wrapper *outside* the reward wrapper,
    so the reward still sees the whole observation). Rewards, infos and episode ends pass unchanged."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or "state" not in space.spaces:
            raise ValueError(f"StateObservation needs a Dict observation with a 'state' key (obs_mode='pixels+state'); got {space}.")
        self.observation_space = space["state"]

    def observation(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return observation["state"]


def state_only(env: gym.Env) -> gym.Env:
    """``env`` itself if its observations are arrays, else :class:`StateObservation` of it."""
    return StateObservation(env) if isinstance(env.observation_space, gym.spaces.Dict) else env


class StatePolicy:
    """A policy on state observations that also accepts the ``pixels+state`` dict (it reads ``state``)."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def __call__(self, obs: Any) -> np.ndarray:
        return self.policy(obs["state"] if isinstance(obs, dict) else obs)

    def reset(self) -> None:
        self.policy.reset()


class ScaleReward(gym.RewardWrapper):
    """Multiplies every reward by ``scale`` (the env's own reward stays in ``info`` where a wrapper put it)."""

    def __init__(self, env: gym.Env, scale: float) -> None:
        super().__init__(env)
        self.scale = float(scale)

    def reward(self, reward: float) -> float:
        return self.scale * float(reward)


@dataclass
class Demos:
    """Expert transitions, one row per step, in episode order (what a replay buffer stores)."""

    obs: np.ndarray
    next_obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    #: episodes played and how many of them completed the task
    episodes: int = 0
    successes: int = 0

    def __len__(self) -> int:
        return int(len(self.actions))


class NormalizedState(BaseFeaturesExtractor):
    """Features = the state observation standardised by fixed statistics (those of the demonstrations),
    clipped to ``+-clip``. Fixed, not running, statistics keep the cloned actor's inputs meaning the
    same for the whole run; they travel with the network (buffers), so its policy needs no env wrapper."""

    def __init__(self, observation_space: gym.spaces.Box, mean: list[float], std: list[float], clip: float = 10.0) -> None:
        super().__init__(observation_space, features_dim=int(np.prod(observation_space.shape)))
        if len(mean) != self.features_dim or len(std) != self.features_dim:
            raise ValueError(f"NormalizedState: mean/std need {self.features_dim} entries, got {len(mean)} and {len(std)}.")
        self.register_buffer("mean", th.as_tensor(np.asarray(mean, dtype=np.float32)))
        self.register_buffer("std", th.as_tensor(np.asarray(std, dtype=np.float32)))
        self.clip = float(clip)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        flat = observations.reshape(observations.shape[0], -1)
        return ((flat - self.mean) / self.std).clamp(-self.clip, self.clip)



def normalizer_policy_kwargs(demos: Demos, *, floor: float = 5e-3, clip: float = 10.0) -> dict[str, Any]:
    """``policy_kwargs`` entries that standardise observations by the demonstrations' mean and std
    (each std at least ``floor``: some terms, like the ball's height, hardly vary in a demonstration)."""
    std = np.maximum(demos.obs.std(axis=0), floor)
    return {
        "features_extractor_class": NormalizedState,
        "features_extractor_kwargs": {"mean": demos.obs.mean(axis=0).tolist(), "std": std.tolist(), "clip": clip},
    }


def play_expert(env: gym.Env, episodes: int, *, noise: float, seed: int) -> Demos:
    """Transitions of ``episodes`` expert episodes in ``env`` (seeds ``seed``, ``seed + 1``, ...).

    ``env`` is the agent's training env, wrappers included, so rewards and time limits are exactly
    what online transitions get. Failed episodes are kept: they are real transitions too.
    """
    if not hasattr(env.unwrapped, "expert"):
        raise TypeError(f"{env.unwrapped!r} has no scripted expert; demo-seeded agents need a stagegym env.")
    rows: dict[str, list] = {k: [] for k in ("obs", "next_obs", "actions", "rewards", "terminated", "truncated")}
    successes = 0
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        expert = env.unwrapped.expert(noise=noise, seed=seed + ep)
        while True:
            action = np.clip(np.asarray(expert.act(obs), dtype=np.float32), env.action_space.low, env.action_space.high)
            next_obs, reward, terminated, truncated, info = env.step(action)
            for key, value in zip(rows, (obs, next_obs, action, reward, terminated, truncated)):
                rows[key].append(value)
            obs = next_obs
            if terminated or truncated:
                break
        successes += bool(info.get("is_success", False))
    return Demos(
        obs=np.asarray(rows["obs"], dtype=np.float32),
        next_obs=np.asarray(rows["next_obs"], dtype=np.float32),
        actions=np.asarray(rows["actions"], dtype=np.float32),
        rewards=np.asarray(rows["rewards"], dtype=np.float32),
        terminated=np.asarray(rows["terminated"], dtype=bool),
        truncated=np.asarray(rows["truncated"], dtype=bool),
        episodes=episodes,
        successes=successes,
    )


def add_demos(buffer: Any, demos: Demos) -> None:
    """Put every demo transition in an SB3 replay buffer (one env; truncations marked as time-outs, so
    SB3 bootstraps through them as it does for its own)."""
    if getattr(buffer, "n_envs", 1) != 1:
        raise ValueError("add_demos fills a one-env replay buffer; make the model with n_envs=1.")
    for i in range(len(demos)):
        done = bool(demos.terminated[i] or demos.truncated[i])
        info = {"TimeLimit.truncated": bool(demos.truncated[i] and not demos.terminated[i])}
        buffer.add(
            demos.obs[i][None],
            demos.next_obs[i][None],
            demos.actions[i][None],
            np.array([demos.rewards[i]], dtype=np.float32),
            np.array([done]),
            [info],
        )


def _actor_head(model: Any):
    """``(params, action(obs), log_std setter)`` of the model's actor: SAC (squashed mean), TD3/DDPG (mu)
    or an on-policy actor-critic (PPO/A2C: the Gaussian's mean)."""
    if hasattr(model, "actor"):  # off-policy
        actor = model.actor
        if hasattr(actor, "get_action_dist_params"):  # SAC

            def act(obs):
                mean, log_std, _ = actor.get_action_dist_params(obs)
                return th.tanh(mean), log_std

        else:

            def act(obs):
                return actor(obs), None

        return list(actor.parameters()), act, None
    policy = model.policy

    def act(obs):
        latent = policy.mlp_extractor.forward_actor(policy.extract_features(obs, policy.pi_features_extractor))
        return policy.action_net(latent), None

    def set_std(std: float) -> None:
        with th.no_grad():
            policy.log_std.fill_(float(np.log(std)))

    params = [*policy.pi_features_extractor.parameters(), *policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    return params, act, set_std


def bc_warm_start(
    model: Any, demos: Demos, *, steps: int, batch_size: int = 256, lr: float = 1e-3, std: float = 0.1, seed: int = 0
) -> list[float]:
    """Behaviour-clone the demonstrations into the actor of an SB3 model (SAC, TD3, DDPG, PPO, A2C).

    The loss is the mean squared error of the actor's deterministic action (SAC: the squashed mean; PPO:
    the Gaussian's mean). The exploration noise is set to ``std``: a SAC actor's log-std is pulled to
    ``log(std)``, a PPO policy's state-independent log-std set to it; left at its initial ~1, the cloned
    policy would explore almost uniformly and undo the warm start in its first episodes. TD3's target
    actor is synced afterwards. Returns the loss every 100 steps (and the last).
    """
    params, act, set_std = _actor_head(model)
    opt = th.optim.Adam(params, lr=lr)
    obs = th.as_tensor(demos.obs, device=model.device)
    target = th.as_tensor(demos.actions, device=model.device)
    gen = th.Generator().manual_seed(seed)
    losses: list[float] = []
    model.policy.set_training_mode(True)
    for step in range(steps):
        idx = th.randint(len(obs), (min(batch_size, len(obs)),), generator=gen)
        action, log_std = act(obs[idx])
        loss = ((action - target[idx]) ** 2).mean()
        if log_std is not None:
            loss = loss + 0.01 * ((log_std - float(np.log(std))) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 100 == 0 or step == steps - 1:
            losses.append(float(loss.detach()))
    model.policy.set_training_mode(False)
    if set_std is not None:
        set_std(std)
    if getattr(model, "actor_target", None) is not None:
        model.actor_target.load_state_dict(model.actor.state_dict())
    return losses


def value_warm_start(model: Any, env: gym.Env, *, episodes: int, steps: int, seed: int, batch_size: int = 256, lr: float = 1e-3) -> float:
    """Fit an on-policy model's value net to the discounted returns of its own (warm-started, stochastic)
    policy over ``episodes`` episodes of ``env``, so PPO's first advantages are not those of a random
    critic. Returns the final loss. (The episodes are not counted as training steps.)"""
    obs_rows, returns = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        rewards: list[float] = []
        while True:
            action, _ = model.predict(obs, deterministic=False)
            obs_rows.append(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            rewards.append(float(reward))
            if terminated or truncated:
                break
        g = 0.0
        out = np.zeros(len(rewards), dtype=np.float32)
        for t in range(len(rewards) - 1, -1, -1):
            g = rewards[t] + model.gamma * g
            out[t] = g
        returns.extend(out.tolist())
    policy = model.policy
    x = th.as_tensor(np.asarray(obs_rows, dtype=np.float32), device=model.device)
    y = th.as_tensor(np.asarray(returns, dtype=np.float32), device=model.device)[:, None]
    params = [*policy.vf_features_extractor.parameters(), *policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]
    opt = th.optim.Adam(params, lr=lr)
    gen = th.Generator().manual_seed(seed)
    loss = th.zeros(())
    for _ in range(steps):
        idx = th.randint(len(x), (min(batch_size, len(x)),), generator=gen)
        loss = ((policy.predict_values(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


def critic_warm_start(model: Any, steps: int, batch_size: int) -> None:
    """Train the critic on what the buffer holds with the actor kept as it is (SB3's own update, with the
    actor's weights, optimiser state and SAC's entropy coefficient restored afterwards)."""
    if steps <= 0:
        return
    from stable_baselines3.common.logger import Logger

    if getattr(model, "_logger", None) is None:
        model.set_logger(Logger(None, []))
    kept = {"actor": copy.deepcopy(model.actor.state_dict()), "opt": copy.deepcopy(model.actor.optimizer.state_dict())}
    if getattr(model, "log_ent_coef", None) is not None:
        kept["ent"] = model.log_ent_coef.detach().clone()
    model.train(gradient_steps=steps, batch_size=batch_size)
    model.actor.load_state_dict(kept["actor"])
    model.actor.optimizer.load_state_dict(kept["opt"])
    if getattr(model, "actor_target", None) is not None:
        model.actor_target.load_state_dict(kept["actor"])
    if "ent" in kept:
        with th.no_grad():
            model.log_ent_coef.copy_(kept["ent"])


class DemoTD3(TD3):
    """TD3 whose actor is held near the demonstrations (and near its own warm start) while it follows Q.

    Actor loss: ``-alpha * Q(s, pi(s)) / mean|Q|`` on the replay batch (the Q term normalised as in
    TD3+BC, Fujimoto & Gu 2021, so ``alpha`` means the same at any reward scale) plus the squared error
    ``|pi(s_d) - a_d|^2`` on a batch of demonstration steps, kept only where ``Q(s_d, a_d) >=
    Q(s_d, pi(s_d))`` if ``q_filter`` (the Q-filter of Nair et al. 2018; measured harmful here: a critic
    fitted mostly on demonstrations rates the actor's own actions higher and drops ~96 % of the term),
    plus ``prior_weight`` times the squared distance to the frozen warm-started actor on the replay
    batch (:meth:`set_prior`). The critic update is TD3's. Before ``actor_start`` env steps
    only the critic learns (the warm-started actor collects the data it is evaluated on).
    """

    def __init__(
        self,
        *args: Any,
        alpha: float = 2.5,
        bc_batch_size: int = 128,
        q_filter: bool = False,
        actor_start: int = 0,
        prior_weight: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self.alpha, self.bc_batch_size, self.q_filter = float(alpha), int(bc_batch_size), bool(q_filter)
        self.actor_start = int(actor_start)
        self.prior_weight = float(prior_weight)
        self.prior: th.nn.Module | None = None
        self.demo_obs: th.Tensor | None = None
        self.demo_actions: th.Tensor | None = None
        super().__init__(*args, **kwargs)

    def set_demos(self, demos: Demos) -> None:
        self.demo_obs = th.as_tensor(demos.obs, device=self.device)
        self.demo_actions = th.as_tensor(demos.actions, device=self.device)

    def set_prior(self) -> None:
        """Freeze a copy of the actor as it is now (after the warm start): with ``prior_weight`` > 0 the
        actor is pulled towards it on every replayed state, not only on the demonstrations' states."""
        self.prior = copy.deepcopy(self.actor).requires_grad_(False)
        self.prior.set_training_mode(False)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if self.prior_weight > 0 and self.prior is None:
            raise RuntimeError("DemoTD3: prior_weight > 0 needs set_prior() after the warm start.")
        if self.demo_obs is None:
            raise RuntimeError("DemoTD3: call set_demos() before learning.")
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        critic_losses, actor_losses, bc_kept = [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = batch.discounts if batch.discounts is not None else self.gamma
            with th.no_grad():
                noise = (th.randn_like(batch.actions) * self.target_policy_noise).clamp(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (self.actor_target(batch.next_observations) + noise).clamp(-1, 1)
                next_q = th.min(th.cat(self.critic_target(batch.next_observations, next_actions), dim=1), dim=1, keepdim=True)[0]
                target = batch.rewards + (1 - batch.dones) * discounts * next_q
            critic_loss = sum(F.mse_loss(q, target) for q in self.critic(batch.observations, batch.actions))
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            critic_losses.append(float(critic_loss.detach()))
            if self._n_updates % self.policy_delay or self.num_timesteps < self.actor_start:
                continue
            pi = self.actor(batch.observations)
            q_pi = self.critic.q1_forward(batch.observations, pi)
            rl_loss = -self.alpha * q_pi.mean() / q_pi.abs().mean().detach().clamp_min(1e-6)
            idx = th.randint(len(self.demo_obs), (min(self.bc_batch_size, len(self.demo_obs)),), device=self.device)
            obs_d, act_d = self.demo_obs[idx], self.demo_actions[idx]
            pi_d = self.actor(obs_d)
            keep = th.ones(len(idx), device=self.device)
            if self.q_filter:
                with th.no_grad():
                    keep = (self.critic.q1_forward(obs_d, act_d) >= self.critic.q1_forward(obs_d, pi_d)).float().squeeze(1)
            bc_loss = (keep * ((pi_d - act_d) ** 2).mean(dim=1)).mean()
            actor_loss = rl_loss + bc_loss
            if self.prior_weight > 0:
                with th.no_grad():
                    pi_0 = self.prior(batch.observations)
                actor_loss = actor_loss + self.prior_weight * ((pi - pi_0) ** 2).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
            actor_losses.append(float(actor_loss.detach()))
            bc_kept.append(float(keep.mean()))
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
            polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
            polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/critic_loss", float(np.mean(critic_losses)))
        if actor_losses:
            self.logger.record("train/actor_loss", float(np.mean(actor_losses)))
            self.logger.record("train/bc_kept", float(np.mean(bc_kept)))


class TD3DemosAgent(SB3Agent):
    """TD3 seeded with the scripted expert's demonstrations, its actor anchored to their clone.

    ``learn``: the expert plays ``demos`` episodes (``budget.extras["demos"]`` overrides) in the run's
    env (time limit ``time_limit``, reward times ``reward_scale``), which go into the replay buffer for
    good; observations are standardised by the demonstrations' statistics; the actor is cloned from them
    (``bc_steps``); for ``actor_start`` steps only the critic learns; then :class:`DemoTD3` trains with
    the TD3+BC-style actor loss plus ``prior_weight`` times the distance to the frozen clone on every
    replayed state. Online steps: ``budget.env_steps``; wall clock: ``budget.wall_time_s`` (demonstrations
    and warm start included). Needs an env with a scripted expert (``env.unwrapped.expert``) and
    ``control="ee"``. It acts on state observations: given ``pixels+state`` (what a learned reward that
    also reads the robot's state makes the bench build), it keeps the ``state`` part for itself
    (:class:`StateObservation` outside the reward wrapper), so the reward still scores the pixels.

    Budget and measured success (Push a Ball, ``obs_mode="state"``, ``reward_type="dense"``, 40 demos,
    one torch thread on a shared 2-core CPU; ``benchmarks/rl_pushball``, success on 50 fresh seeds):
    ``env_steps=100_000, wall_time_s=1500`` (25 min; ~65 env steps/s, so the wall clock ends it near
    100k steps) reaches 76 % (the clone it starts from: 42 %; on the 10 curve seeds 40 % -> 80-90 %
    from 5k steps on). Plain TD3 / SAC / PPO in the same budget: 0 %.
    """

    name = "td3-demos"
    cost: ClassVar[int] = 2
    doc: ClassVar[str] = "TD3 from expert demos (replay buffer + BC warm start, actor anchored to the clone)"

    def __init__(
        self,
        *,
        demos: int = 40,
        demo_noise: float = 0.1,
        bc_steps: int = 3000,
        reward_scale: float = 100.0,
        time_limit: int | None = 150,
        alpha: float = 0.3,
        prior_weight: float = 1.0,
        actor_start: int = 3000,
        n_steps: int = 3,
        normalize: bool = True,
        eval_freq: int = 0,
        eval_episodes: int = 3,
        algo_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__("td3", eval_freq=eval_freq, eval_episodes=eval_episodes, algo_kwargs=algo_kwargs)
        self.name = type(self).name
        if demos < 1:
            raise ValueError(f"{self.name}: demos must be >= 1 (the agent is seeded with them), got {demos}.")
        self.demos, self.demo_noise, self.bc_steps = int(demos), float(demo_noise), int(bc_steps)
        self.reward_scale, self.time_limit, self.normalize = float(reward_scale), time_limit, bool(normalize)
        self.td3_kwargs = {"alpha": alpha, "prior_weight": prior_weight, "actor_start": actor_start, "n_steps": n_steps}
        self.demo_data: Demos | None = None

    def training_env(self, make_env: EnvFactory) -> gym.Env:
        """The run's env with this agent's time limit and reward scale (demonstrations and training both use
        it), observing the state part of a ``pixels+state`` observation."""
        env = state_only(make_env())
        if self.time_limit is not None:
            env = gym.wrappers.TimeLimit(env, int(self.time_limit))
        return ScaleReward(env, self.reward_scale) if self.reward_scale != 1.0 else env

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        from stable_baselines3.common.logger import configure
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.noise import NormalActionNoise
        from stable_baselines3.common.vec_env import DummyVecEnv

        t0 = time.perf_counter()
        episodes = int(budget.extra("demos", self.demos))
        self.demo_data = demos = play_expert(self.training_env(make_env), episodes, noise=self.demo_noise, seed=100_000 + 1000 * seed)
        venv = DummyVecEnv([lambda: Monitor(self.training_env(make_env))])
        venv.seed(seed)
        dim = int(np.prod(venv.action_space.shape))
        policy_kwargs = {"net_arch": [256, 256], **(normalizer_policy_kwargs(demos) if self.normalize else {})}
        kwargs: dict[str, Any] = {
            "buffer_size": max(budget.env_steps + len(demos) + 1, 1000),  # the demonstrations are never overwritten
            "learning_starts": 0,
            "action_noise": NormalActionNoise(np.zeros(dim), 0.1 * np.ones(dim)),
            "policy_kwargs": policy_kwargs,
            **self.td3_kwargs,
            "q_filter": False,
            **self.algo_kwargs,
        }
        th.manual_seed(seed)
        self.model = DemoTD3(policy_for(venv.observation_space), venv, seed=seed, device="cpu", verbose=0, **kwargs)
        add_demos(self.model.replay_buffer, demos)
        self.model.set_demos(demos)
        bc_losses = bc_warm_start(self.model, demos, steps=self.bc_steps, seed=seed)
        self.model.set_prior()
        if log_dir is not None:
            self.model.set_logger(configure(str(Path(log_dir) / self.name), ["csv"]))
        t_seed = time.perf_counter() - t0
        remaining = Budget(budget.env_steps, budget.planner_iterations, max(budget.wall_time_s - t_seed, 0.0), budget.extras)
        self.model.learn(budget.env_steps, callback=_callbacks(self, make_env, remaining, seed))
        self.stats = {
            "train_steps": float(self.model.num_timesteps),
            "train_seconds": time.perf_counter() - t0,
            "demos": float(episodes),
            "demo_steps": float(len(demos)),
            "demo_successes": float(demos.successes),
            "bc_loss": bc_losses[-1] if bc_losses else float("nan"),
        }
        venv.close()

    def policy(self, env: gym.Env) -> Policy:
        if self.model is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        return StatePolicy(SB3Policy(self.model))
