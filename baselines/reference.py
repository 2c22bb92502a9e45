"""The two reference agents that bound every results table: ``random`` from below, ``expert`` from above.

They learn nothing and need nothing but the env (no torch, no demonstrations), so they cost nothing to
run and the benchmark's own tests use them. Registered in the ``stagegym.agents`` entry-point group.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from stagegym.contracts import Agent, Budget, EnvFactory, Expert, Obs, Policy


class RandomPolicy:
    """Uniform actions from the agent's own generator (not the env's), so runs repeat exactly.

    ``reset`` keeps the generator running: reseeding it per episode would replay the same actions in
    every episode, which is no longer a random baseline.
    """

    def __init__(self, space: gym.spaces.Box, rng: np.random.Generator) -> None:
        self.space, self.rng = space, rng

    def __call__(self, obs: Obs) -> np.ndarray:
        del obs
        return self.rng.uniform(self.space.low, self.space.high).astype(self.space.dtype)

    def reset(self) -> None:
        return None


class _UntrainedAgent(Agent):
    """An agent that learns nothing: ``learn`` only keeps the run's seed for its policies' generators."""

    def __init__(self) -> None:
        super().__init__()
        self.seed = 0

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        del make_env, budget, log_dir
        self.seed = int(seed)
        self.stats = {"train_steps": 0.0}


class RandomAgent(_UntrainedAgent):
    """Uniform random actions in the action box: the floor every method must beat."""

    name = "random"
    cost = 0
    doc = "uniform random actions (lower bound)"

    def policy(self, env: gym.Env) -> Policy:
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"the random agent needs a Box action space, got {space}; use it on stagegym envs.")
        return RandomPolicy(space, np.random.default_rng(self.seed))


class ExpertPolicy:
    """Acts with ``env.unwrapped.expert()``, made anew for every episode.

    The scripted expert reads the episode's object poses when it is made, so it must be made after each
    ``env.reset``: :meth:`reset` does that (the evaluator calls it after every reset). A caller that does
    not call ``reset`` still gets a fresh expert, because the env's public ``episode`` counter changing
    is noticed on the next action. Each expert gets its own seed from the policy's generator, so a noisy
    expert repeats exactly for a given agent seed and draws nothing from the env's generator.
    """

    def __init__(self, env: gym.Env, noise: float, mistake: str | None, rng: np.random.Generator) -> None:
        self.env, self.noise, self.mistake, self.rng = env, noise, mistake, rng
        self._expert: Expert | None = None
        self._episode = -1

    def reset(self) -> None:
        self._new_expert()

    def _new_expert(self) -> Expert:
        base = self.env.unwrapped
        self._expert = base.expert(noise=self.noise, mistake=self.mistake, seed=int(self.rng.integers(2**31)))
        self._episode = base.episode
        return self._expert

    def __call__(self, obs: Obs) -> np.ndarray:
        expert = self._expert
        if expert is None or self.env.unwrapped.episode != self._episode:
            expert = self._new_expert()
        return expert.act(obs)


class ExpertAgent(_UntrainedAgent):
    """The env's scripted expert (optionally noisy or with a mistake mode): the ceiling of the table.

    It learns nothing; ``noise``/``mistake`` (agent_kwargs) give degraded experts for reward-quality
    checks (a reward model should score a ``mistake`` expert lower).
    """

    name = "expert"
    cost = 0
    doc = "the env's scripted expert (upper bound)"

    def __init__(self, noise: float = 0.0, mistake: str | None = None) -> None:
        super().__init__()
        self.noise, self.mistake = float(noise), mistake

    def policy(self, env: gym.Env) -> Policy:
        if not callable(getattr(env.unwrapped, "expert", None)):
            raise TypeError(f"the expert agent needs a stagegym env with a scripted expert, got {env.unwrapped!r}.")
        return ExpertPolicy(env, self.noise, self.mistake, np.random.default_rng(self.seed))


__all__ = ["ExpertAgent", "ExpertPolicy", "RandomAgent", "RandomPolicy"]
