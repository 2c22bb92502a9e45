"""The time-contrastive (TCN) reward, plugin ``tcn``: how far the current frame looks from the
demonstrations at the same point of the episode.

A TCN embedding (:class:`~stagegym.wrappers.features.tcn.TCNFeature` on single frames) is trained on
the expert episodes of a dataset, so that frames close in time embed close and, with cross-episode
positives, frames of different demonstrations at the same progress too. The demonstrations' mean
embedding at ``bins`` evenly spaced progress points is the *reference*; at step ``t`` the reward is
``-|phi(frame_t) - reference(t / horizon)|``, ``horizon`` being the demonstrations' mean length.

The step count ``t`` is the reward state (``{"t": (B,) int64}``): :meth:`TCNRewardModel.score` reads it
and returns ``t + 1``, so a planner scoring candidates from copies of the live state sees the same
time index the live episode does, and nothing in the model changes while it scores.

Files are one zip, read by the shared model-file reader (:mod:`stagegym.wrappers.model_file`):
``model.json`` (settings, horizon, what the model was fitted on) and ``arrays.safetensors`` (the
encoder's weights and the reference). Loading runs no code from the file, caps every member's size
and checks every field's type and every array's shape against the settings.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from stagegym.contracts import RewardModel, RewardOutput, RewardPlugin, RewardState
from stagegym.wrappers.base import LearnedReward
from stagegym.wrappers.features.tcn import TCNFeature
from stagegym.wrappers.model_file import FittedOn, ModelFileError, from_json, read_model_zip, safetensors_arrays

FILE_FORMAT = "stagegym-tcn-reward"
#: 2: a zip of model.json + arrays.safetensors (1 was a bare safetensors file with JSON metadata)
FILE_VERSION = 2
REFIT = "fit a new one with `stagegym rewards fit tcn --data DEMOS.h5 --out tcn.zip`"


@dataclass
class TCNRewardConfig:
    """Settings of :class:`TCNRewardModel` (``stagegym rewards fit tcn`` makes one flag per field).

    Attributes:
        size: frames are resized to ``size x size`` before embedding.
        dim: embedding size.
        window: positive window of the triplet loss, in steps either side of the anchor.
        cross_episode: share of positives taken from another demonstration at the same progress
            (it makes the embedding ignore where the objects were placed).
        margin: triplet margin (embeddings are unit vectors, so distances are in [0, 2]).
        steps: optimiser steps; batch: triplets per step; lr: Adam learning rate.
        bins: progress points of the reference.
        seed: initialisation and triplet sampling.
        max_seconds: stop training after this long (None: no limit).
    """

    size: int = 64
    dim: int = 32
    window: int = 3
    cross_episode: float = 0.5
    margin: float = 0.2
    steps: int = 300
    batch: int = 64
    lr: float = 1e-3
    bins: int = 50
    seed: int = 0
    max_seconds: float | None = None

    def validate(self) -> None:
        if self.bins < 2:
            raise ValueError(f"TCNRewardConfig.bins must be >= 2 (the reference spans progress 0 to 1); got {self.bins}.")
        if self.steps < 1 or self.batch < 1 or not self.lr > 0:
            raise ValueError(f"TCNRewardConfig: steps and batch must be >= 1 and lr > 0; got {self.steps}, {self.batch}, {self.lr}.")
        self.feature()  # checks size, dim, window, margin and cross_episode

    def feature(self) -> TCNFeature:
        """The untrained single-frame TCN these settings describe."""
        return TCNFeature(
            stack=1, size=self.size, dim=self.dim, window=self.window, cross_episode=self.cross_episode,
            margin=self.margin, steps=self.steps, batch=self.batch, lr=self.lr, seed=self.seed, max_seconds=self.max_seconds,
        )  # fmt: skip


class TCNRewardModel(RewardModel):
    """Reward ``-|phi(frame) - reference(t / horizon)|`` of a TCN embedding ``phi`` (see the module docstring).

    Its reward state is the step count ``t`` of each episode (0 at the reset frame).
    """

    name: ClassVar[str] = "tcn"
    obs_keys = ("pixels",)

    def __init__(self, config: TCNRewardConfig | None = None) -> None:
        self.config = config if config is not None else TCNRewardConfig()
        self.config.validate()
        self.feature = self.config.feature()
        self.reference: np.ndarray | None = None
        self.horizon = 0
        self.fitted_on: FittedOn | None = None

    # ------------------------------------------------------------------ contract
    @property
    def env_id(self) -> str | None:
        return self.fitted_on.env_id if self.fitted_on is not None else None

    def env_kwargs(self) -> dict[str, Any]:
        """The image size and camera of the demonstrations: the reference was embedded from those frames."""
        return self.fitted_on.image_kwargs() if self.fitted_on is not None else {}

    def init_state(self, batch: int = 1) -> RewardState:
        return {"t": np.zeros(int(batch), dtype=np.int64)}

    def score(self, observations: dict[str, np.ndarray], state: RewardState) -> tuple[RewardOutput, RewardState]:
        reference = self._fitted()
        t = np.asarray(state["t"], dtype=np.int64)
        pixels = np.asarray(observations["pixels"])
        if pixels.ndim != 4 or pixels.shape[0] != t.shape[0] or pixels.dtype != np.uint8:
            raise ValueError(
                f"the tcn reward scores uint8 frames (B, H, W, 3), one per episode of the state (B={t.shape[0]}); "
                f"got {pixels.dtype} {pixels.shape}."
            )
        z = self.embed(pixels)
        distance = np.linalg.norm(z - reference[self.reference_index(t)], axis=1).astype(np.float64)
        return RewardOutput(reward=-distance), {"t": t + 1}

    def reference_index(self, t: np.ndarray) -> np.ndarray:
        """The reference bin of step ``t``: progress ``t / horizon``, the last bin once past the horizon."""
        bins = len(self._fitted())
        return np.minimum(np.rint(np.asarray(t) / self.horizon * (bins - 1)).astype(np.int64), bins - 1)

    def embed(self, frames: np.ndarray, batch: int = 256) -> np.ndarray:
        """Unit embeddings ``(N, dim)`` of uint8 frames ``(N, H, W, 3)``."""
        if len(frames) == 0:
            return np.zeros((0, self.config.dim), dtype=np.float32)
        return np.concatenate([self.feature.transform({"pixels": frames[i : i + batch]}) for i in range(0, len(frames), batch)])

    def fit(self, dataset: Any) -> TCNRewardModel:
        """Train the embedding on the dataset's successful expert episodes, then build the reference."""
        experts = dataset.expert()
        if not experts.episodes:
            raise ValueError(
                f"the tcn reward learns from successful expert episodes; the dataset has none ({dataset.summary()}). "
                "Record some with `stagegym demos collect ENV --episodes N` or record_rollouts(make_env, N)."
            )
        if any(ep.pixels is None for ep in experts):
            raise ValueError("the tcn reward needs camera frames: record the demonstrations with pixels=True.")
        frames = np.concatenate([ep.pixels for ep in experts])
        episodes = np.concatenate([np.full(ep.num_frames, i, dtype=np.int64) for i, ep in enumerate(experts)])
        self.feature.fit({"pixels": frames}, episodes=episodes)
        z = self.embed(frames)
        bins = self.config.bins
        which = np.concatenate([np.rint(ep.progress * (bins - 1)).astype(np.int64) for ep in experts])
        self.reference = np.stack(
            [z[which == b].mean(axis=0) if np.any(which == b) else np.zeros(z.shape[1], np.float32) for b in range(bins)]
        ).astype(np.float32)
        self.horizon = max(int(round(np.mean([ep.num_steps for ep in experts]))), 1)
        meta = dataset.meta
        self.fitted_on = FittedOn(meta.env_id, int(meta.width), int(meta.height), meta.camera)
        self.fitted_on.camera = self.fitted_on.image_kwargs().get("camera")  # the name, never "the default"
        return self

    @property
    def losses(self) -> list[float]:
        """The triplet loss of each training step of the last :meth:`fit`."""
        return self.feature.losses

    def _fitted(self) -> np.ndarray:
        if self.reference is None:
            raise RuntimeError("the tcn reward model is not fitted: call fit(dataset) or TCNRewardModel.load(path).")
        return self.reference

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write one zip: ``model.json`` and ``arrays.safetensors`` (see the module docstring)."""
        from safetensors.numpy import save as st_save

        reference = self._fitted()
        doc = TCNDocument(FILE_FORMAT, FILE_VERSION, self.config, self.horizon, self.fitted_on)
        arrays = {**self.feature.arrays(), "reference": reference}
        blob = st_save({k: np.ascontiguousarray(v) for k, v in arrays.items()})
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr("model.json", json.dumps(asdict(doc), indent=1))
            z.writestr("arrays.safetensors", blob)

    @classmethod
    def load(cls, path: str | Path) -> TCNRewardModel:
        """Read a file written by :meth:`save`; a missing, foreign, oversized or damaged file, a field of
        the wrong type or an array of the wrong shape is a ModelFileError saying what to do."""
        path = Path(path)
        doc = read_document(path)
        raw = _read(path, ("arrays.safetensors",)).members["arrays.safetensors"]
        arrays = safetensors_arrays(raw, str(path), REFIT)
        cfg = doc.config
        model = cls(cfg)
        reference = np.asarray(arrays.pop("reference", np.zeros(0)))
        if reference.shape != (cfg.bins, cfg.dim) or reference.dtype != np.float32 or not np.isfinite(reference).all():
            raise ModelFileError(
                f"{path}: the reference must be finite float32 of shape (bins, dim) = ({cfg.bins}, {cfg.dim}) as model.json says, "
                f"got {reference.dtype} {reference.shape}; {REFIT}."
            )
        # the encoder's state dict, loaded strictly (a missing, extra or misshapen tensor is an error)
        if not arrays or any(not k.startswith("net.") for k in arrays):
            raise ModelFileError(f"{path}: expected the encoder's 'net.*' tensors besides the reference, got {sorted(arrays)}; {REFIT}.")
        if not all(np.isfinite(v).all() for v in arrays.values()):
            raise ModelFileError(f"{path}: the encoder weights are not all finite; {REFIT}.")
        try:
            model.feature.load_arrays(arrays)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # torch: RuntimeError for a misshapen tensor
            raise ModelFileError(f"{path}: the encoder weights do not fit the settings in model.json ({type(exc).__name__}: {exc}); {REFIT}.") from exc
        model.reference, model.horizon, model.fitted_on = reference, doc.horizon, doc.fitted_on
        return model


@dataclass
class TCNDocument:
    """``model.json`` of a tcn reward file, checked field by field on load (:func:`~stagegym.wrappers.model_file.from_json`)."""

    format: str
    version: int
    config: TCNRewardConfig
    horizon: int
    fitted_on: FittedOn

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be a positive int (steps of a demonstration), got {self.horizon}")
        self.config.validate()


def _read(path: Path, members: tuple[str, ...]):
    return read_model_zip(path, fmt=FILE_FORMAT, version=FILE_VERSION, required=("arrays.safetensors",), read=members, refit=REFIT)


def read_document(path: str | Path) -> TCNDocument:
    """The checked ``model.json`` of the tcn reward file at ``path``, without decompressing its tensors."""
    path = Path(path)
    return from_json(TCNDocument, _read(path, ()).document, f"{path}: model.json")


def make_tcn_reward(env: gym.Env, model_path: str | Path | None = None, **options: Any) -> gym.Env:
    """Entry point ``tcn``: wrap ``env`` with the model at ``model_path`` (``options``: ``check_env_id``)."""
    if model_path is None:
        raise ValueError(
            "the tcn reward needs model_path=PATH of a fitted model; make one with `stagegym demos collect ENV --out demos.h5` "
            "then `stagegym rewards fit tcn --data demos.h5 --out tcn.zip`."
        )
    check = bool(options.pop("check_env_id", True))
    if options:
        raise TypeError(f"unknown tcn reward options {sorted(options)}; it takes model_path and check_env_id.")
    return LearnedReward(env, TCNRewardModel.load(model_path), check_env_id=check)


def tcn_env_kwargs(model_path: str | Path | None = None, **options: Any) -> dict[str, Any]:
    """The env kwargs of the model at ``model_path`` (image size and camera), read from its ``model.json`` only."""
    del options
    if model_path is None:
        return {}
    return read_document(model_path).fitted_on.image_kwargs()


plugin = RewardPlugin(
    "tcn",
    wrap=make_tcn_reward,
    model=TCNRewardModel,
    config=TCNRewardConfig,
    env_kwargs=tcn_env_kwargs,
    doc="time-contrastive embedding: distance to the demonstrations at the same progress",
)

__all__ = ["TCNRewardConfig", "TCNRewardModel", "make_tcn_reward", "plugin", "tcn_env_kwargs"]
