"""The contracts between stagegym's parts, in one module: what an env factory, a policy, an agent, a
budget, a reward model and a reward plugin are.

Everything above the env layer is written against these types only: the bench knows agents and rewards
through :class:`Agent`, :class:`RewardModel` and :class:`RewardPlugin`, planners know the env through
the planner face documented on :class:`stagegym.envs.base.StageEnv`, and third-party plugins implement
the same classes as the built-ins (see ``stagegym/templates/``).

**Reward models are stateless at their core.** :meth:`RewardModel.score` maps a batch of *independent*
observations plus a batch of reward states to rewards and new states, and never mutates anything.
Everything episodic (smoothing windows, stage order, frame stacks, a stage machine, a time window) lives
in the :data:`RewardState`, a dict of arrays with a leading batch axis that :meth:`RewardModel.init_state`
creates. The wrapper (:class:`stagegym.wrappers.base.LearnedReward`) owns the live episode's state; a
planner scores ``K`` candidates by tiling a copy of it ``K`` times (:func:`tile_state`), so planning can
never change the rewards of the live episode.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

#: an observation: an array, or a dict of arrays for the ``pixels+state`` / depth modes
Obs = Any
#: a batch of observations with a leading batch axis (an array, or a dict of such arrays)
ObsBatch = Any
#: makes a fresh env with the run's reward plugin already applied
EnvFactory = Callable[[], gym.Env]
#: the episodic memory of a reward model for a batch of episodes: arrays with a leading batch axis
RewardState = dict[str, np.ndarray]
#: one point of a learning curve: at least ``env_steps`` and ``success`` (a rate in [0, 1])
CurvePoint = dict[str, float]


# ====================================================================== acting
@runtime_checkable
class Policy(Protocol):
    """Acts in one env. ``reset()`` is called after every ``env.reset`` (a new episode), so a policy
    never has to guess episode boundaries from the env's internals."""

    def __call__(self, obs: Obs) -> np.ndarray: ...

    def reset(self) -> None: ...


class FunctionPolicy:
    """A stateless function ``obs -> action`` as a :class:`Policy` (its ``reset`` does nothing)."""

    def __init__(self, fn: Callable[[Obs], np.ndarray]) -> None:
        self.fn = fn

    def __call__(self, obs: Obs) -> np.ndarray:
        return self.fn(obs)

    def reset(self) -> None:
        return None


def as_policy(policy: Policy | Callable[[Obs], np.ndarray]) -> Policy:
    """``policy`` itself if it has ``reset``, else wrapped in :class:`FunctionPolicy`."""
    return policy if callable(getattr(policy, "reset", None)) else FunctionPolicy(policy)


@dataclass(frozen=True)
class Budget:
    """Limits of one training run.

    ``env_steps``: interaction steps (RL, data collection); ``planner_iterations``: CEM rounds per
    planning step; ``wall_time_s``: stop training after this; ``extras``: agent-specific limits
    (e.g. ``{"demos": 20}``), read by the agents that know them and ignored by the others.
    """

    env_steps: int = 10_000
    planner_iterations: int = 3
    wall_time_s: float = 600.0
    extras: Mapping[str, Any] = field(default_factory=dict)

    def extra(self, name: str, default: Any) -> Any:
        return self.extras.get(name, default)


class Agent(ABC):
    """A method the benchmark can train and evaluate (an SB3 algorithm, a planner, an imitation baseline).

    ``learn`` trains with at most ``budget`` (a planner may only fit a model, or do nothing);
    ``policy(env)`` returns a :class:`Policy` for one evaluation env (made by the same factory, so it
    carries the run's reward plugin). After ``learn``, ``stats`` holds numbers for the results table
    (``train_steps``, ``train_seconds``, ...) and ``curve`` the learning curve, if the agent keeps one.
    ``cost`` is a rough rank of how long a run takes: the bench starts expensive runs first.
    """

    name: ClassVar[str] = ""
    cost: ClassVar[int] = 1
    doc: ClassVar[str] = ""

    def __init__(self) -> None:
        self.stats: dict[str, float] = {}
        self.curve: list[CurvePoint] = []

    @abstractmethod
    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None: ...

    @abstractmethod
    def policy(self, env: gym.Env) -> Policy: ...


# ====================================================================== rewards
@dataclass
class RewardOutput:
    """Batched output of :meth:`RewardModel.score`.

    ``reward``: float array ``(B,)``; ``stage``: int array ``(B,)`` of the predicted stage, or None for
    rewards without a stage estimate; ``potential``: float array ``(B,)`` of estimated task progress in
    [0, 1] for progress-estimating rewards (None otherwise); ``extras``: named ``(B, ...)`` diagnostics.
    """

    reward: np.ndarray
    stage: np.ndarray | None = None
    potential: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)


class RewardModel(ABC):
    """A reward learned from demonstrations. It sees observations only, never ground-truth info.

    Subclasses implement :meth:`score` as a pure function of ``(observations, state)``; they declare the
    observation keys they read (:attr:`obs_keys`) and the env kwargs they need (:meth:`env_kwargs`:
    obs mode, image size, depth, camera), which the bench merges into every env of a run and which
    :class:`~stagegym.wrappers.base.LearnedReward` checks against the env it wraps.
    """

    name: ClassVar[str] = ""
    #: observation keys :meth:`score` reads (``pixels``, ``depth``, ``state``)
    obs_keys: tuple[str, ...] = ("pixels",)

    def env_kwargs(self) -> dict[str, Any]:
        """The ``gym.make`` kwargs an env must have for this model (e.g. ``obs_mode``, ``width``)."""
        return {}

    @property
    def env_id(self) -> str | None:
        """The env the model was fitted on (None: any)."""
        return None

    @property
    def train_seeds(self) -> list[list[int]] | None:
        """Seed ranges ``[[lo, hi], ...]`` of the episodes it was fitted on (None: unknown or not fitted
        from data); evaluation refuses data from these seeds as not held out."""
        return None

    def init_state(self, batch: int = 1) -> RewardState:
        """The reward state of ``batch`` fresh episodes (before their reset observation is scored)."""
        del batch
        return {}

    @abstractmethod
    def score(self, observations: ObsBatch, state: RewardState) -> tuple[RewardOutput, RewardState]:
        """Rewards of a batch of independent observations, one per episode of ``state``, and the new
        states. Must not modify ``state`` (callers keep it to score other candidates from it)."""

    @abstractmethod
    def fit(self, dataset: Any) -> RewardModel:
        """Fit on a demonstration dataset (:class:`stagegym.data.Dataset`); return self."""

    @abstractmethod
    def save(self, path: str | Path) -> None:
        """Write the model; files must load without running code (no pickle)."""

    @classmethod
    @abstractmethod
    def load(cls, path: str | Path) -> RewardModel:
        """Read a model written by :meth:`save`."""


def tile_state(state: RewardState, k: int) -> RewardState:
    """``k`` copies of a batch-1 state (a planner's K candidates, all starting from the live state)."""
    out = {}
    for key, arr in state.items():
        arr = np.asarray(arr)
        if arr.shape[:1] != (1,):
            raise ValueError(f"tile_state needs a batch-1 reward state; {key!r} has shape {arr.shape}.")
        out[key] = np.repeat(arr, k, axis=0)
    return out


def copy_state(state: RewardState) -> RewardState:
    return {k: np.array(v, copy=True) for k, v in state.items()}


def states_equal(a: RewardState, b: RewardState) -> bool:
    """Whether two reward states are identical (same keys, shapes and bits; NaN equals NaN)."""
    return a.keys() == b.keys() and all(
        np.asarray(a[k]).shape == np.asarray(b[k]).shape and np.array_equal(a[k], b[k], equal_nan=np.asarray(a[k]).dtype.kind == "f")
        for k in a
    )


#: ``wrap(env, **kwargs) -> env`` with the plugin's reward in ``reward``
RewardWrap = Callable[..., gym.Env]


@dataclass(frozen=True)
class RewardPlugin:
    """What a ``stagegym.rewards`` entry point names: how to wrap an env, and how to fit and configure.

    Attributes:
        name: the registry name (``--reward NAME``).
        wrap: ``wrap(env, **kwargs)``, the env with this reward (kwargs from the grid's ``reward_kwargs``).
        model: the :class:`RewardModel` class (None for the simulator's own rewards).
        config: the model's config dataclass: ``stagegym rewards fit NAME`` makes one flag per field.
        env_kwargs: ``env_kwargs(**reward_kwargs) -> dict``: the env kwargs this plugin needs with these
            kwargs (e.g. read from the model file), merged by the bench into every env of the run.
        doc: one line for listings.
    """

    name: str
    wrap: RewardWrap
    model: type[RewardModel] | None = None
    config: type | None = None
    env_kwargs: Callable[..., dict[str, Any]] | None = None
    doc: str = ""

    def required_env_kwargs(self, **reward_kwargs: Any) -> dict[str, Any]:
        return dict(self.env_kwargs(**reward_kwargs)) if self.env_kwargs is not None else {}


# ====================================================================== experts
class Expert(Protocol):
    """A scripted expert: ``env.unwrapped.expert(noise=..., mistake=..., seed=...)`` returns one, made
    after ``reset`` for that episode; ``act(obs)`` gives the next action."""

    def act(self, obs: Obs) -> np.ndarray: ...


__all__ = [
    "Agent",
    "Budget",
    "CurvePoint",
    "EnvFactory",
    "Expert",
    "FunctionPolicy",
    "Obs",
    "ObsBatch",
    "Policy",
    "RewardModel",
    "RewardOutput",
    "RewardPlugin",
    "RewardState",
    "as_policy",
    "copy_state",
    "states_equal",
    "tile_state",
]
