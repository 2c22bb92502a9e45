"""The ``teleop-replay`` wrapper and policy: online generation with signal blending (the cloth-folding
paper's eq. 1), ``exe = P * outside + (1 - P) * predicted``.

The *predicted* signal is the TDNN's next motor command (12 arm joint angles and 2 finger openings) turned
into the env's action by the env's public :meth:`~stagegym.envs.nextage.robot.NextageEnv.action_for`
(joint targets at the predicted angles, a hand closed as far as its predicted opening); the *outside*
signal is the action of whoever drives the env (an agent, an operator). ``P = 0`` replays the demonstrated
motion alone (:class:`TeleopPolicy`, the ``teleop-replay`` agent), ``P = 1`` leaves the agent's action as it
is and only the reward remains.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym.contracts import Obs, RewardPlugin
from stagegym.wrappers.base import LearnedReward, reward_observation
from stagegym.wrappers.teleop.config import MOTORS, TeleopConfig
from stagegym.wrappers.teleop.files import REFIT, read_document
from stagegym.wrappers.teleop.model import TeleopModel


def check_robot(env: gym.Env) -> None:
    """Teleop-replay drives an env with the Nextage's motor face (``motor_signals``, ``action_for``)."""
    base = env.unwrapped
    if not (callable(getattr(base, "motor_signals", None)) and callable(getattr(base, "action_for", None))):
        raise TypeError(f"teleop-replay drives the Nextage Open envs (stagegym/ClothFold-v0); {type(base).__name__} has no motor_signals/action_for.")


def command_action(env: gym.Env, command: np.ndarray, binary_grip: bool = False) -> np.ndarray:
    """The env action that executes a motor command ``(14,)``: arm joint targets at the commanded angles,
    each hand closed by how far its commanded opening is below fully open (+1 closed, -1 open); with
    ``binary_grip`` (:attr:`TeleopConfig.binary_grip`) a hand whose commanded opening is below half open is
    closed fully and any other opened fully, as the demonstrations' hand commands are."""
    from stagegym.envs.nextage.robot import OPEN

    command = np.asarray(command, dtype=np.float64)
    grip = 1.0 - 2.0 * command[12:MOTORS] / OPEN
    if binary_grip:
        grip = np.where(grip > 0.0, 1.0, -1.0)
    return env.unwrapped.action_for(command[:12], grip)


def blend(outside: np.ndarray, predicted: np.ndarray, p: float) -> np.ndarray:
    """Eq. 1 of the cloth-folding paper: ``P * outside + (1 - P) * predicted``."""
    return (p * np.asarray(outside, np.float64) + (1.0 - p) * np.asarray(predicted, np.float64)).astype(np.float32)


class TeleopReplay(LearnedReward):
    """``env`` driven by the blend of the agent's action and the model's predicted motion, with the model's reward.

    Each ``step(action)`` executes :func:`blend` of ``action`` and the action of the command the model predicted
    from the last observation (read from the reward state, so :meth:`get_state`/:meth:`set_state` restore it
    too). The reward is the model's (imitation of the predicted motion and features, plus potential-based
    progress along the demonstrations); ``info`` adds ``outside_action``, ``predicted_action`` and
    ``executed_action``. Planners see the reward as any learned reward's (the model scores copies of the state).
    """

    def __init__(self, env: gym.Env, model: TeleopModel, P: float = 0.0, *, check_env_id: bool = True) -> None:  # noqa: N803 - the paper's name
        check_robot(env)
        if not 0.0 <= float(P) <= 1.0:
            raise ValueError(f"teleop-replay: P is the outside signal's share of the executed command, in [0, 1]; got {P}.")
        super().__init__(env, model, check_env_id=check_env_id)
        self.P = float(P)

    def predicted_action(self) -> np.ndarray | None:
        """The action of the command predicted for this step (None before the first reset)."""
        predicted = self.reward_state["predicted"][0]
        if not np.isfinite(predicted).all():
            return None
        return command_action(self.env, self.model.motors(predicted[None])[0], self.model.config.binary_grip)

    def step(self, action):
        outside = np.asarray(action, dtype=np.float32)
        shape = self.action_space.shape
        if outside.shape != shape or not np.isfinite(outside).all():
            raise ValueError(f"teleop-replay: the action must be finite of shape {shape}; got {outside.dtype} {outside.shape}.")
        predicted = self.predicted_action()
        executed = outside if predicted is None else np.clip(blend(outside, predicted, self.P), -1.0, 1.0)
        obs, reward, terminated, truncated, info = super().step(executed)
        extra = {"outside_action": outside, "executed_action": executed}
        if predicted is not None:
            extra["predicted_action"] = predicted
        return obs, reward, terminated, truncated, {**info, **extra}


class TeleopPolicy:
    """The model alone (``P = 0``) as a :class:`~stagegym.contracts.Policy` of one env: it keeps its own window."""

    def __init__(self, env: gym.Env, model: TeleopModel) -> None:
        check_robot(env)
        self.env, self.model = env, model
        self.state = model.init_state(1)

    def reset(self) -> None:
        self.state = self.model.init_state(1)

    def __call__(self, obs: Obs) -> np.ndarray:
        out, self.state = self.model.score(reward_observation(self.model, obs, self.env), self.state)
        return command_action(self.env, out.extras["command"][0], self.model.config.binary_grip)


def _need_path(model_path: str | Path | None) -> Path:
    if model_path is None:
        raise ValueError(f"the teleop-replay reward needs model_path=PATH of a fitted model; {REFIT}.")
    return Path(model_path)


def make_teleop_replay(env: gym.Env, model_path: str | Path | None = None, P: float = 1.0, check_env_id: bool = True) -> TeleopReplay:  # noqa: N803
    """Entry point ``teleop-replay``: ``env`` with the model at ``model_path``. As a reward plugin the agent's
    action goes through unchanged (``P = 1``); a lower ``P`` blends in the model's predicted motion."""
    return TeleopReplay(env, TeleopModel.load(_need_path(model_path)), P=P, check_env_id=check_env_id)


def teleop_env_kwargs(model_path: str | Path | None = None, **options: Any) -> dict[str, Any]:
    """The env kwargs of the model at ``model_path`` (camera, image size), from its ``model.json`` alone."""
    del options
    if model_path is None:
        return {}
    return read_document(_need_path(model_path)).fitted_on.image_kwargs()


plugin = RewardPlugin(
    name="teleop-replay",
    wrap=make_teleop_replay,
    model=TeleopModel,
    config=TeleopConfig,
    env_kwargs=teleop_env_kwargs,
    doc="DCAE + TDNN online generation: imitation of the predicted motion, progress along the demonstrations, eq. 1 blending",
)

__all__ = ["TeleopPolicy", "TeleopReplay", "blend", "check_robot", "command_action", "make_teleop_replay", "plugin", "teleop_env_kwargs"]
