"""The reward wrappers: :class:`LearnedReward` (any :class:`~stagegym.contracts.RewardModel`), :class:`EnvReward`
(the simulator's own sparse/dense reward), and the ``stagegym.rewards`` plugin registry.

A *reward plugin* is a :class:`~stagegym.contracts.RewardPlugin` named by an entry point of the
``stagegym.rewards`` group (the built-ins too, in stagegym's pyproject), so a third party's package adds one
with::

    [project.entry-points."stagegym.rewards"]
    my-reward = "my_package.rewards:plugin"

and ``make_reward("my-reward", env)`` or ``stagegym bench --reward my-reward`` resolve it like ours.
``stagegym/templates/reward.py`` is a complete plugin to copy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym import plugins
from stagegym.contracts import (
    RewardModel,
    RewardOutput,
    RewardPlugin,
    RewardState,
    copy_state,
)
from stagegym.envs.base import env_reward

ENTRY_POINT_GROUP = plugins.GROUPS["rewards"]


def observation_keys(space: gym.Space) -> tuple[str, ...]:
    """The keys an observation of ``space`` offers a reward model (a bare image counts as ``pixels``,
    a bare vector as ``state``)."""
    if isinstance(space, gym.spaces.Dict):
        return tuple(space.spaces)
    return ("pixels",) if len(space.shape or ()) == 3 else ("state",)


def reward_observation(model: RewardModel, obs: Any, env: gym.Env) -> dict[str, np.ndarray]:
    """The batch-1 dict of the observation keys ``model`` reads, from one observation of ``env``.

    ``pixels`` missing from a state observation come from the env's observation camera
    (``env.unwrapped.camera_frame()``), so a pixel reward can drive an agent that acts on states.
    """
    if isinstance(obs, dict):
        src = obs
    elif np.ndim(obs) == 3:
        src = {"pixels": obs}
    else:
        src = {"state": obs}
    out: dict[str, np.ndarray] = {}
    for key in model.obs_keys:
        if key in src:
            out[key] = np.asarray(src[key])[None]
        elif key == "pixels":
            out[key] = env.unwrapped.camera_frame()[None]
        else:
            raise KeyError(f"the {model.name or type(model).__name__} reward reads {key!r}, which the observation lacks ({sorted(src)}).")
    return out


@dataclass
class RewardEnvState:
    """The state of an env under a learned reward: the env's own (``env.get_state()``) and the reward's."""

    env: np.ndarray
    reward: RewardState


class LearnedReward(gym.Wrapper):
    """Replace the env's reward with a :class:`RewardModel`'s, scored from the observation alone.

    The wrapper owns the live episode's reward state (:attr:`reward_state`, batch 1): it starts it at
    ``reset`` and scores the reset observation too (so frame histories and smoothing see every frame,
    as when the model was evaluated on recorded episodes; the result goes to the reset ``info``). The
    env's own reward goes to ``info["env_reward"]``, the model's stage estimate (if any) to
    ``info["reward_stage"]``, its potential to ``info["reward_potential"]`` and its extras to
    ``info["reward_<name>"]``. :meth:`get_state` / :meth:`set_state` cover env and reward together.

    The checks every learned reward needs happen here, before the first step: the env id the model was
    fitted on (``check_env_id=False`` skips it), the observation keys it reads, and the env kwargs it
    declares (image size, depth, camera).
    """

    def __init__(self, env: gym.Env, model: RewardModel, *, check_env_id: bool = True) -> None:
        super().__init__(env)
        self.model = model
        self.check_env(env, model, check_env_id=check_env_id)
        self.reward_state: RewardState = model.init_state(1)
        self.last_output: RewardOutput | None = None

    @staticmethod
    def check_env(env: gym.Env, model: RewardModel, *, check_env_id: bool = True) -> None:
        """Raise a ValueError saying how to make the env if ``model`` cannot score it."""
        name = model.name or type(model).__name__
        base = env.unwrapped
        spec = getattr(base, "spec", None) or env.spec
        env_id = getattr(spec, "id", None)
        if check_env_id and env_id is not None and model.env_id not in (None, env_id):
            raise ValueError(
                f"the {name} model was fitted on {model.env_id} demonstrations, not {env_id}; fit one on this env's "
                "data, or pass check_env_id=False to use it anyway."
            )
        need = model.env_kwargs()
        keys = observation_keys(env.observation_space)
        has_camera = callable(getattr(base, "camera_frame", None))
        for key in model.obs_keys:
            if key in keys or (key == "pixels" and has_camera):
                continue
            if key == "depth":
                raise ValueError(f"the {name} reward reads depth; make the env with depth=True (and obs_mode='pixels' or 'pixels+state').")
            raise ValueError(f"the {name} reward reads {key!r}; make the env with obs_mode='pixels+state' (got keys {keys}).")
        for kw in ("width", "height", "camera", "depth"):
            if kw in need and hasattr(base, kw) and getattr(base, kw) != need[kw]:
                hint = ", ".join(f"{k}={need[k]!r}" for k in ("width", "height", "camera", "depth") if k in need)
                raise ValueError(
                    f"the {name} model needs {kw}={need[kw]!r}, the env has {kw}={getattr(base, kw)!r}; make the env with {hint}."
                )

    def _score(self, obs: Any) -> RewardOutput:
        out, self.reward_state = self.model.score(reward_observation(self.model, obs, self.env), self.reward_state)
        self.last_output = out
        return out

    @staticmethod
    def diagnostics(out: RewardOutput, i: int = 0) -> dict[str, Any]:
        """The ``info`` entries of episode ``i`` of a batched output."""
        info: dict[str, Any] = {}
        if out.stage is not None:
            info["reward_stage"] = int(out.stage[i])
        if out.potential is not None:
            info["reward_potential"] = float(out.potential[i])
        for key, value in out.extras.items():
            info[f"reward_{key}"] = np.asarray(value)[i]
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.reward_state = self.model.init_state(1)
        out = self._score(obs)
        return obs, {**info, **self.diagnostics(out)}

    def step(self, action):
        obs, env_reward_, terminated, truncated, info = self.env.step(action)
        out = self._score(obs)
        info = {**info, "env_reward": float(env_reward_), **self.diagnostics(out)}
        return obs, float(out.reward[0]), terminated, truncated, info

    def get_state(self) -> RewardEnvState:
        """Env state and a copy of the live reward state; :meth:`set_state` restores both."""
        return RewardEnvState(self.env.unwrapped.get_state(), copy_state(self.reward_state))

    def set_state(self, state: RewardEnvState) -> None:
        if not isinstance(state, RewardEnvState):
            raise ValueError(f"LearnedReward.set_state expects the RewardEnvState of get_state(); got {type(state).__name__}.")
        self.env.unwrapped.set_state(state.env)
        self.reward_state = copy_state(state.reward)


class EnvReward(gym.Wrapper):
    """The env's own reward, ``sparse`` or ``dense``, whatever ``reward_type`` the env was made with.

    Both are functions of the ground truth the env reports (``stage_completed``, ``potential``), so this
    wrapper may read them: it is the reference the learned rewards are compared against.
    """

    def __init__(self, env: gym.Env, kind: str) -> None:
        if kind not in ("sparse", "dense"):
            raise ValueError(f"EnvReward kind must be 'sparse' or 'dense', got {kind!r}")
        super().__init__(env)
        self.kind = kind
        #: the env's potential after the last reset or step (the dense reward is its change)
        self.previous_potential = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.previous_potential = float(info["potential"])
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "env_reward": float(reward)}
        out = env_reward(self.kind, info["stage_completed"], self.previous_potential, info["potential"])
        self.previous_potential = float(info["potential"])
        return obs, out, terminated, truncated, info


def sparse_reward(env: gym.Env) -> gym.Env:
    """+1 per stage completed (the env's sparse reward)."""
    return EnvReward(env, "sparse")


def dense_reward(env: gym.Env) -> gym.Env:
    """Potential-based shaping on ground-truth stage progress (the env's dense reward)."""
    return EnvReward(env, "dense")


sparse = RewardPlugin("sparse", sparse_reward, doc="+1 per stage completed (the simulator's ground truth)")
dense = RewardPlugin("dense", dense_reward, doc="potential-based shaping on the simulator's stage progress")

#: gymnasium wrappers known to leave the reward alone (planners may look through them)
_REWARD_NEUTRAL = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker", "RecordEpisodeStatistics", "RecordVideo", "RenderCollection")


def find_reward_wrapper(env: gym.Env) -> EnvReward | LearnedReward | None:
    """The outermost reward wrapper of ``env``'s chain (None: the env's own reward).

    Raises ValueError for a wrapper that changes the reward in a way a planner cannot evaluate (a
    ``gymnasium.RewardWrapper`` or another ``*Reward*`` wrapper), instead of silently ignoring it.
    """
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, (EnvReward, LearnedReward)):
            return e
        name = type(e).__name__
        if isinstance(e, gym.RewardWrapper) or ("Reward" in name and name not in _REWARD_NEUTRAL):
            raise ValueError(
                f"{name} changes the reward in a way the planner cannot evaluate; make it a LearnedReward "
                "(a RewardModel with score(obs, state)) or pass the planner an explicit reward (CEMConfig.reward)."
            )
        e = e.env
    return None


def available_rewards() -> dict[str, Any]:
    """Every registered reward plugin, by name (the ``stagegym.rewards`` entry points, not yet loaded)."""
    return plugins.available("rewards")


def load_reward_plugin(name: str) -> RewardPlugin:
    """The :class:`RewardPlugin` registered as ``name`` (a bare ``wrap(env, **kw)`` function is accepted too)."""
    if name not in available_rewards() and ":" not in name:
        try:
            plugins.load("rewards", name)
        except plugins.PluginError as exc:  # unknown: a KeyError listing the registered ones
            raise KeyError(str(exc)) from exc
    obj = plugins.load("rewards", name)  # a registered plugin that does not import raises PluginError
    if isinstance(obj, RewardPlugin):
        return obj
    if callable(obj):
        return RewardPlugin(name, obj, doc=(obj.__doc__ or "").strip().split("\n")[0])
    raise TypeError(f"reward plugin {name!r} names {obj!r}, not a stagegym.contracts.RewardPlugin or a wrap(env, **kwargs) function.")


def make_reward(name: str, env: gym.Env, **kwargs: Any) -> gym.Env:
    """Wrap ``env`` with the reward plugin registered as ``name``."""
    return load_reward_plugin(name).wrap(env, **kwargs)


def load_model_file(path: Any) -> tuple[str, RewardModel]:
    """``(plugin name, model)`` of a model file written by any plugin's ``save``: each plugin with a model
    class reads it in turn (each refuses another plugin's format), so a third party's files load too."""
    from pathlib import Path

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no reward model at {path}; fit one with `stagegym rewards fit NAME --data DEMOS.h5 --out {path}`.")
    refusals = []
    for name in available_rewards():
        try:
            plugin = load_reward_plugin(name)
        except (KeyError, ImportError, plugins.PluginError):
            continue
        if plugin.model is None:
            continue
        try:
            return name, plugin.model.load(path)
        except ValueError as exc:  # each plugin's ModelFileError is a ValueError
            refusals.append(f"{name}: {exc}")
    from stagegym.wrappers.model_file import ModelFileError

    raise ModelFileError(f"{path} is not a model file any reward plugin reads:\n  " + "\n  ".join(refusals))


__all__ = [
    "ENTRY_POINT_GROUP",
    "EnvReward",
    "LearnedReward",
    "RewardEnvState",
    "RewardModel",
    "RewardOutput",
    "available_rewards",
    "dense",
    "find_reward_wrapper",
    "load_model_file",
    "load_reward_plugin",
    "make_reward",
    "observation_keys",
    "reward_observation",
    "sparse",
]
