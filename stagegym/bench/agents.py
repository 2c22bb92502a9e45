"""The agent registry of the benchmark, resolved lazily by import path, plus two reference agents.

Agents live in different modules with heavy imports (torch, SB3) and some are still being written;
naming them by ``"module:attr"`` means the registry costs nothing to import, a grid without PPO never
imports torch, and a missing module turns into a clear error (or, for the quick grid, a skip) only
for the agents actually asked for. Third-party packages add agents through the ``stagegym.agents``
entry-point group (``name = "pkg.module:Class"``), like reward plugins; ``"pkg.module:Class"`` also
works directly as an agent name.

``random`` (uniform actions) and ``expert`` (the env's scripted expert) bound every table from below
and above, and need nothing but the env, so the benchmark's own tests use them.
"""

from __future__ import annotations

import dataclasses
import importlib
import typing
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym.contracts import Agent, Budget, EnvFactory, Policy

AGENT_ENTRY_POINT_GROUP = "stagegym.agents"


@dataclass(frozen=True)
class AgentSpec:
    """Where an agent class lives and the constructor kwargs its name implies.

    ``cost`` orders the grid (expensive runs start first, so parallel workers finish together);
    it is a rough rank, not a time.
    """

    target: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    cost: int = 1
    doc: str = ""

    @property
    def module(self) -> str:
        return self.target.split(":", 1)[0]


AGENTS: dict[str, AgentSpec] = {
    "random": AgentSpec("stagegym.bench.agents:RandomAgent", cost=0, doc="uniform random actions (lower bound)"),
    "expert": AgentSpec("stagegym.bench.agents:ExpertAgent", cost=0, doc="the env's scripted expert (upper bound)"),
    "cem-sim": AgentSpec("stagegym.baselines.planning:CEMAgent", cost=3, doc="CEM planning in the simulator (get_state/set_state)"),
    "cem-latent": AgentSpec("stagegym.baselines.planning.latent:LatentCEMAgent", cost=3, doc="BODA's learner: stage-wise CEM in a learned latent model"),
    "ppo": AgentSpec("stagegym.baselines.sb3:SB3Agent", {"algo": "ppo"}, cost=2, doc="Stable-Baselines3 PPO"),
    "sac": AgentSpec("stagegym.baselines.sb3:SB3Agent", {"algo": "sac"}, cost=2, doc="Stable-Baselines3 SAC"),
    "td3": AgentSpec("stagegym.baselines.sb3:SB3Agent", {"algo": "td3"}, cost=2, doc="Stable-Baselines3 TD3"),
    "a2c": AgentSpec("stagegym.baselines.sb3:SB3Agent", {"algo": "a2c"}, cost=2, doc="Stable-Baselines3 A2C"),
    "ddpg": AgentSpec("stagegym.baselines.sb3:SB3Agent", {"algo": "ddpg"}, cost=2, doc="Stable-Baselines3 DDPG"),
    "bc": AgentSpec("stagegym.baselines.bc:BCAgent", cost=1, doc="behaviour cloning from expert demos"),
    "bco": AgentSpec("stagegym.baselines.bco:BCOAgent", cost=1, doc="behaviour cloning from observation"),
    "tcn": AgentSpec("stagegym.baselines.tcn:TCNAgent", cost=2, doc="time-contrastive embedding reward + PPO"),
}


class AgentUnavailable(ImportError):
    """An agent's module (or class) does not import; the message says which and what to do."""


def known_agents() -> dict[str, AgentSpec]:
    """Built-in agents plus those registered in the ``stagegym.agents`` entry-point group."""
    out = dict(AGENTS)
    for ep in entry_points(group=AGENT_ENTRY_POINT_GROUP):
        out.setdefault(ep.name, AgentSpec(ep.value, doc=f"entry point of {ep.dist.name if ep.dist else '?'}"))
    return out


def agent_spec(name: str) -> AgentSpec:
    """The spec of a registered name, or of a literal ``module:Class``; unknown names list the known ones."""
    agents = known_agents()
    if name in agents:
        return agents[name]
    if ":" in name:
        return AgentSpec(name)
    raise ValueError(
        f"unknown agent {name!r}; known: {', '.join(sorted(agents))}. "
        "Name a class directly as 'package.module:Class', or register one in the 'stagegym.agents' entry-point group."
    )


def load_agent_class(name: str) -> type[Agent]:
    """Import the agent's class; raise :class:`AgentUnavailable` (saying how to fix it) if it does not import."""
    spec = agent_spec(name)
    module_name, _, attr = spec.target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise AgentUnavailable(
            f"agent {name!r} needs module {module_name}, which does not import ({type(exc).__name__}: {exc}). "
            f"Drop it from --agent, or install what it needs (e.g. pip install -e '.[rl]' for SB3 agents)."
        ) from exc
    try:
        cls = getattr(module, attr)
    except AttributeError:
        raise AgentUnavailable(f"agent {name!r}: module {module_name} has no {attr!r} (registry target {spec.target}).") from None
    return cls


def agent_available(name: str) -> tuple[bool, str]:
    """``(True, "")`` if the agent imports, else ``(False, why)``; for the quick grid's skip notes."""
    try:
        load_agent_class(name)
    except (AgentUnavailable, ValueError) as exc:
        return False, str(exc)
    return True, ""


def _coerce(hint: Any, value: Any) -> Any:
    """A TOML table (dict) for a parameter typed as a dataclass (or ``Dataclass | None``) becomes
    that dataclass, recursively, so grid files can set e.g. ``[agent_kwargs.cem-sim.config]``."""
    if not isinstance(value, dict):
        return value
    candidates = [hint, *typing.get_args(hint)]
    for cand in candidates:
        if isinstance(cand, type) and dataclasses.is_dataclass(cand):
            try:
                hints = typing.get_type_hints(cand)
            except Exception:  # noqa: BLE001 - unresolvable annotations: pass the fields through
                hints = {}
            return cand(**{k: _coerce(hints.get(k), v) for k, v in value.items()})
    return value


def _coerce_kwargs(cls: type, kwargs: dict[str, Any]) -> dict[str, Any]:
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:  # noqa: BLE001
        return kwargs
    return {k: _coerce(hints.get(k), v) for k, v in kwargs.items()}


def make_agent(name: str, **kwargs: Any) -> Agent:
    """Instantiate an agent: the registry's kwargs for ``name``, overridden by ``kwargs`` (dicts for
    dataclass-typed parameters are turned into those dataclasses)."""
    cls = load_agent_class(name)
    merged = _coerce_kwargs(cls, {**agent_spec(name).kwargs, **kwargs})
    try:
        return cls(**merged)
    except TypeError as exc:
        raise TypeError(f"agent {name!r} ({agent_spec(name).target}) rejected kwargs {sorted(merged)}: {exc}") from exc


def agent_cost(name: str) -> int:
    try:
        return agent_spec(name).cost
    except ValueError:
        return 1


# ---------------------------------------------------------------------- reference agents
class _RandomPolicy:
    """Uniform actions from the agent's own generator (not the env's), so runs repeat exactly."""

    def __init__(self, space: gym.spaces.Box, rng: np.random.Generator) -> None:
        self.space, self.rng = space, rng

    def __call__(self, obs: Any) -> np.ndarray:
        del obs
        return self.rng.uniform(self.space.low, self.space.high).astype(self.space.dtype)


class RandomAgent(Agent):
    """Uniform random actions in the action box: the floor every method must beat."""

    name = "random"

    def __init__(self) -> None:
        super().__init__()
        self.seed = 0

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        del make_env, budget, log_dir
        self.seed = int(seed)
        self.stats = {"train_steps": 0.0}

    def policy(self, env: gym.Env) -> Policy:
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"random agent needs a Box action space, got {space}.")
        return _RandomPolicy(space, np.random.default_rng(self.seed))


class _ExpertPolicy:
    """Acts with ``env.unwrapped.expert()``, re-created at the start of every episode.

    The scripted expert reads the episode's object poses when it is made, so it must be made after
    each ``reset``; the policy notices a new episode by the env's step counter being back at 0.
    """

    def __init__(self, env: gym.Env, noise: float, mistake: str | None) -> None:
        self.env, self.noise, self.mistake = env, noise, mistake
        self._expert: Any = None

    def __call__(self, obs: Any) -> np.ndarray:
        base = self.env.unwrapped
        if self._expert is None or base._elapsed == 0:
            self._expert = base.expert(noise=self.noise, mistake=self.mistake)
        return self._expert.act(obs)


class ExpertAgent(Agent):
    """The env's scripted expert (optionally noisy or with a mistake mode): the ceiling of the table.

    It learns nothing; ``noise``/``mistake`` (agent_kwargs) give degraded experts for reward-quality
    checks (a reward model should score a ``mistake`` expert lower).
    """

    name = "expert"

    def __init__(self, noise: float = 0.0, mistake: str | None = None) -> None:
        super().__init__()
        self.noise, self.mistake = float(noise), mistake

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        del make_env, budget, seed, log_dir
        self.stats = {"train_steps": 0.0}

    def policy(self, env: gym.Env) -> Policy:
        if not hasattr(env.unwrapped, "expert"):
            raise TypeError(f"expert agent needs a stagegym env with a scripted expert, got {env.unwrapped!r}.")
        return _ExpertPolicy(env, self.noise, self.mistake)
