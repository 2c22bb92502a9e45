"""The ``stage-terminal`` entry point: wrap an env with a fitted model file."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym

from stagegym.contracts import RewardPlugin
from stagegym.wrappers.base import LearnedReward
from stagegym.wrappers.stage_terminal.config import StageTerminalConfig
from stagegym.wrappers.features import feature_class
from stagegym.wrappers.stage_terminal.document import read_document
from stagegym.wrappers.stage_terminal.model import StageTerminalModel, required_env_kwargs


def _need_path(model_path: str | Path | None) -> Path:
    if model_path is None:
        raise ValueError(
            "the stage-terminal reward needs model_path=PATH of a fitted model; make one with "
            "`stagegym demos collect ENV --out demos.h5` then `stagegym rewards fit stage-terminal --data demos.h5 --out model.zip`."
        )
    return Path(model_path)


def load_configured(model_path: str | Path | None, **options: Any) -> StageTerminalModel:
    """The model at ``model_path`` with the run-time ``options`` (weights, smoothing, stage order) applied."""
    model = StageTerminalModel.load(_need_path(model_path))
    if options:
        model.set_options(**options)
    return model


def make_stage_terminal(env: gym.Env, model_path: str | Path | None = None, *, check_env_id: bool = True, **options: Any) -> LearnedReward:
    """Entry point ``stage-terminal``: ``env`` with the learned stage-terminal reward of the model at ``model_path``.

    ``options`` change how it scores (``w_stage``, ``w_terminal``, ``reward``, ``stage_reward``,
    ``terminal_reward``, ``smoothing``, ``monotone``, ``hysteresis``); ``check_env_id=False`` allows a
    model fitted on another env.
    """
    return LearnedReward(env, load_configured(model_path, **options), check_env_id=check_env_id)


def stage_terminal_env_kwargs(model_path: str | Path | None = None, **options: Any) -> dict[str, Any]:
    """The env kwargs the model at ``model_path`` needs (image size, camera, depth), from its
    ``model.json`` alone: the bench asks for them per run, so the estimators are not loaded here."""
    del options  # scoring options do not change what the model reads
    doc = read_document(_need_path(model_path))
    keys = set(feature_class(doc.feature.name).inputs)
    if doc.config.get("terminal") == "siamese":
        keys.add("pixels")
    if doc.config.get("proprio"):
        keys.add("state")
    meta = {**asdict(doc.meta), **doc.meta.image_kwargs()}  # a camera recorded as None is the env's default, by name
    return required_env_kwargs(meta, sorted(keys))


plugin = RewardPlugin(
    name="stage-terminal",
    wrap=make_stage_terminal,
    model=StageTerminalModel,
    config=StageTerminalConfig,
    env_kwargs=stage_terminal_env_kwargs,
    doc="stage classifier + terminal classifier on visual features (HOG / CNN / TCN / depth with KNN / SVM / RF)",
)
