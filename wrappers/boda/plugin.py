"""The ``boda``, ``boda-A`` and ``boda-B`` entry points: an env wrapped with a fitted BODA model file.

:class:`BODAWrapper` is a :class:`~stagegym.wrappers.base.LearnedReward` (so planners find the model and
score candidates from copies of its reward state) that also reports BODA's verdict of each step in
``info["boda"]``: ``"pass"``, ``"fail"`` or ``"none"`` (not asked on this step).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym.contracts import RewardPlugin
from stagegym.wrappers.base import LearnedReward
from stagegym.wrappers.boda.config import BODAConfig
from stagegym.wrappers.boda.files import read_document
from stagegym.wrappers.boda.machine import VERDICTS
from stagegym.wrappers.boda.model import BODAReward


class BODAWrapper(LearnedReward):
    """A LearnedReward with BODA's verdict in ``info["boda"]`` and its target stage in ``info["boda_target"]``."""

    def _verdict(self, info: dict[str, Any]) -> dict[str, Any]:
        out = self.last_output
        if out is None or "judge" not in out.extras:
            return info
        return {**info, "boda": VERDICTS[int(np.asarray(out.extras["judge"])[0])], "boda_target": int(np.asarray(out.extras["target"])[0])}

    def reset(self, **kwargs):
        obs, info = super().reset(**kwargs)
        return obs, self._verdict(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._verdict(info)


def _need_path(model_path: str | Path | None) -> Path:
    if model_path is None:
        raise ValueError(
            "the boda reward needs model_path=PATH of a fitted model; make one with `stagegym demos collect ENV --negatives 24 "
            "--out demos.h5` then `stagegym rewards fit boda --data demos.h5 --out boda.zip`."
        )
    return Path(model_path)


def wrapper_for(variant: str):
    """The ``wrap(env, model_path=..., **options)`` of one variant (``boda``, ``boda-A``, ``boda-B``)."""

    def wrap(env: gym.Env, model_path: str | Path | None = None, *, check_env_id: bool = True, **options: Any) -> BODAWrapper:
        if "variant" in options and options["variant"] != variant:
            raise TypeError(f"the {variant} plugin is the {variant} variant; use the {options['variant']} plugin for that one.")
        options.pop("variant", None)
        model = BODAReward.load(_need_path(model_path)).with_options(variant=variant, **options)
        return BODAWrapper(env, model, check_env_id=check_env_id)

    wrap.__name__ = f"make_{variant.replace('-', '_')}"
    wrap.__doc__ = f"Entry point ``{variant}``: ``env`` with the BODA reward of the model at ``model_path`` ({variant} variant)."
    return wrap


def boda_env_kwargs(model_path: str | Path | None = None, **options: Any) -> dict[str, Any]:
    """The env kwargs the model at ``model_path`` needs (image size, camera; the state too for a ``grip`` or
    ``proprio`` model), from its ``model.json`` alone."""
    del options
    if model_path is None:
        return {}
    doc = read_document(model_path)
    state = bool(doc.grip_terms) or doc.proprio_dim > 0
    return {**doc.fitted_on.image_kwargs(), **({"obs_mode": "pixels+state"} if state else {})}


make_boda, make_boda_a, make_boda_b = wrapper_for("boda"), wrapper_for("boda-A"), wrapper_for("boda-B")
plugin = RewardPlugin("boda", make_boda, BODAReward, BODAConfig, boda_env_kwargs, "stage classifiers judged by BODA (Siamese action and environment-change modules)")
plugin_a = RewardPlugin("boda-A", make_boda_a, BODAReward, BODAConfig, boda_env_kwargs, "BODA without the environment-change module (action module only)")
plugin_b = RewardPlugin("boda-B", make_boda_b, BODAReward, BODAConfig, boda_env_kwargs, "BODA without the action module (environment-change module only)")
