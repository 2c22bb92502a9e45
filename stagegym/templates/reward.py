"""Template: a new learned reward plugin in ~60 lines. Copy it, rename, and replace fit/score.

Reward: how close the camera frame is to the mean last frame of the expert demonstrations (a "goal
image"), as an exponential moving average over the episode. The average is the *reward state*: ``score``
is pure, so planners can score candidates from copies of the live episode's state. Ship it with::

    [project.entry-points."stagegym.rewards"]
    goal-image = "my_package.goal_image:plugin"

then ``stagegym bench --reward goal-image`` with ``[reward_kwargs.goal-image] model_path = "goal.safetensors"``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stagegym.contracts import RewardModel, RewardOutput, RewardPlugin, RewardState
from stagegym.wrappers.base import LearnedReward


@dataclass
class GoalImageConfig:
    """Attributes:
    decay: weight of the previous average in the moving average, in [0, 1).
    """

    decay: float = 0.5


class GoalImageReward(RewardModel):
    name = "goal-image"
    obs_keys = ("pixels",)

    def __init__(self, config: GoalImageConfig | None = None) -> None:
        self.config = config or GoalImageConfig()
        self.goal = np.zeros(0, dtype=np.float32)
        self.meta: dict[str, Any] = {}

    def env_kwargs(self) -> dict[str, Any]:
        return {"width": self.meta["width"], "height": self.meta["height"]} if self.meta else {}

    @property
    def env_id(self) -> str | None:
        return self.meta.get("env_id")

    def fit(self, dataset) -> GoalImageReward:
        last = [ep.pixels[-1] for ep in dataset.episodes if ep.kind == "expert"]
        if not last:
            raise ValueError("the goal-image reward needs expert episodes in the dataset.")
        self.goal = np.mean(last, axis=0, dtype=np.float32)
        self.meta = {"env_id": dataset.meta.env_id, "width": dataset.meta.width, "height": dataset.meta.height}
        return self

    def init_state(self, batch: int = 1) -> RewardState:
        return {"avg": np.zeros(batch), "seen": np.zeros(batch, dtype=bool)}

    def score(self, observations: dict[str, np.ndarray], state: RewardState) -> tuple[RewardOutput, RewardState]:
        frames = np.asarray(observations["pixels"], dtype=np.float32)
        closeness = 1.0 - np.abs(frames - self.goal).mean(axis=(1, 2, 3)) / 255.0
        d = self.config.decay
        avg = np.where(state["seen"], d * state["avg"] + (1 - d) * closeness, closeness)
        return RewardOutput(reward=avg, potential=avg), {"avg": avg, "seen": np.ones_like(state["seen"])}

    def save(self, path: str | Path) -> None:
        from safetensors.numpy import save_file

        meta = {"config": json.dumps(asdict(self.config)), "meta": json.dumps(self.meta)}
        save_file({"goal": self.goal}, str(path), metadata=meta)

    @classmethod
    def load(cls, path: str | Path) -> GoalImageReward:
        from safetensors import safe_open

        with safe_open(str(path), framework="numpy") as f:  # arrays and JSON only: nothing runs
            meta, goal = f.metadata() or {}, f.get_tensor("goal")
        model = cls(GoalImageConfig(**json.loads(meta["config"])))
        model.goal, model.meta = goal.astype(np.float32), json.loads(meta["meta"])
        return model


def make_goal_image(env, model_path: str | Path, **kwargs: Any) -> LearnedReward:
    return LearnedReward(env, GoalImageReward.load(model_path), **kwargs)


plugin = RewardPlugin(
    "goal-image", make_goal_image, model=GoalImageReward, config=GoalImageConfig,
    env_kwargs=lambda model_path, **_: GoalImageReward.load(model_path).env_kwargs(), doc="template: closeness to a goal image",
)  # fmt: skip
