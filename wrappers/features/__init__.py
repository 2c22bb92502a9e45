"""Visual features for stage and terminal classifiers (the paper's Sec. 3.2): HOG, depth, pretrained CNN, TCN.

Every feature has one interface, :class:`Feature`:

* ``transform(obs) -> (N, D) float32``: ``obs`` maps observation keys to batched arrays,
  ``pixels`` ``(N, H, W, 3)`` uint8 and ``depth`` ``(N, H, W, 1)`` float32; a feature with
  ``stack = d > 1`` (TCN) takes ``(N, d, H, W, C)`` stacks of the last ``d`` frames instead.
* ``fit(obs, labels=None, episodes=None)``: features that learn (TCN) train here on consecutive
  frames of episodes (``episodes[i]`` the episode id of frame ``i``); the others return ``self``.
* ``transform_sequence(obs, episodes)``: frames of whole episodes in, one feature row per frame out
  (builds the stacks, batches the work).
* ``state() -> (config, arrays)`` and :func:`feature_from_state`: a JSON-able config and named numpy
  arrays, written into safetensors files by the reward models: no pickle anywhere.

This module holds the interface (defined before the feature modules are imported, which import it).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

Obs = dict[str, np.ndarray]


class Feature(ABC):
    """A map from batched observations to ``(N, D)`` float32 feature rows."""

    #: registry name (``hog``, ``cnn``, ``depth``, ``tcn``)
    name: ClassVar[str] = ""
    #: observation keys read (an env must provide them: ``depth`` needs ``depth=True``)
    inputs: ClassVar[tuple[str, ...]] = ("pixels",)
    #: whether :meth:`fit` learns something (then it must run on training folds only)
    trainable: ClassVar[bool] = False
    #: frames per sample (1: single frames; d > 1: stacks of the last d frames)
    stack: int = 1
    #: rows per batch in :meth:`transform_sequence`
    batch_size: int = 256
    #: constructor kwargs that name files to read (a model file refuses them: it must be self-contained)
    file_kwargs: ClassVar[tuple[str, ...]] = ()

    def fit(self, obs: Obs, labels: np.ndarray | None = None, episodes: np.ndarray | None = None) -> Feature:
        """Learn from training frames (no-op unless :attr:`trainable`)."""
        del obs, labels, episodes
        return self

    @abstractmethod
    def transform(self, obs: Obs) -> np.ndarray:
        """``(N, D)`` float32 features of a batch (stacks when :attr:`stack` > 1)."""

    @property
    @abstractmethod
    def dim(self) -> int:
        """Feature length D."""

    @abstractmethod
    def config(self) -> dict[str, Any]:
        """Constructor kwargs (JSON-able) that rebuild this feature with :func:`feature_from_state`."""

    def arrays(self) -> dict[str, np.ndarray]:
        """Learned or loaded parameters as named arrays (empty for fixed features)."""
        return {}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`arrays` returned."""
        if arrays:
            raise ValueError(f"feature {self.name!r} has no parameters, got arrays {sorted(arrays)}")

    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {"name": self.name, "kwargs": self.config()}, self.arrays()

    def check_obs(self, obs: Obs) -> None:
        """Raise a clear error when an observation this feature needs is missing."""
        for key in self.inputs:
            if key not in obs:
                hint = (
                    "make the env with depth=True (and obs_mode='pixels' or 'pixels+state')"
                    if key == "depth"
                    else "make the env with obs_mode='pixels' or 'pixels+state'"
                )
                raise KeyError(f"feature {self.name!r} needs the {key!r} observation, which is missing ({sorted(obs)} given); {hint}.")

    def transform_sequence(self, obs: Obs, episodes: np.ndarray | None = None) -> np.ndarray:
        """One feature row per frame of concatenated episodes (stacks built within each episode)."""
        self.check_obs(obs)
        n = len(next(iter(obs[k] for k in self.inputs)))
        if episodes is None:
            episodes = np.zeros(n, dtype=np.int64)
        index = stack_indices(np.asarray(episodes), self.stack) if self.stack > 1 else None
        out = []
        for i in range(0, n, self.batch_size):
            if index is None:
                batch = {k: obs[k][i : i + self.batch_size] for k in self.inputs}
            else:
                batch = {k: obs[k][index[i : i + self.batch_size]] for k in self.inputs}
            out.append(np.asarray(self.transform(batch), dtype=np.float32))
        if not out:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.concatenate(out)

    def save(self, path: str | Path) -> None:
        """Write config + arrays to one safetensors file (the config in its JSON metadata)."""
        import json

        from safetensors.numpy import save_file

        config, arrays = self.state()
        save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(path), metadata={"feature": json.dumps(config)})

    @staticmethod
    def load(path: str | Path) -> Feature:
        """Read a file written by :meth:`save` (no code runs from the file)."""
        import json

        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no feature file at {path}")
        try:
            from safetensors import safe_open

            with safe_open(str(path), framework="numpy") as f:
                meta = f.metadata() or {}
            arrays = load_file(str(path))
        except (SafetensorError, OSError, ValueError) as exc:
            raise ValueError(f"{path} is not a readable safetensors feature file ({exc}).") from exc
        if "feature" not in meta:
            raise ValueError(f"{path} has no 'feature' metadata; it was not written by Feature.save().")
        return feature_from_state(json.loads(meta["feature"]), arrays)


def stack_indices(episodes: np.ndarray, d: int) -> np.ndarray:
    """``(N, d)`` indices of the last ``d`` frames of each frame, oldest first, within its episode.

    Frames are consecutive within each episode (as :meth:`Dataset.frames` lays them out); before an
    episode's first frame the first frame repeats, as the online history does right after a reset.
    """
    episodes = np.asarray(episodes)
    n = len(episodes)
    starts = np.zeros(n, dtype=np.int64)
    if n:
        new = np.r_[True, episodes[1:] != episodes[:-1]]
        first = np.flatnonzero(new)
        starts = first[np.cumsum(new) - 1]
    i = np.arange(n)[:, None] + np.arange(-d + 1, 1)[None, :]
    return np.maximum(i, starts[:, None])


class FrameHistory:
    """The last ``d`` frames of each episode of a batch, for stack features at run time, as explicit state.

    ``shapes`` maps observation keys to ``(frame shape, dtype)``. The state (:meth:`init_state`) holds
    ``hist_<key>`` ``(B, d, *shape)`` and ``hist_count`` ``(B,)``; :meth:`push` is pure. Before an
    episode's first frame the first frame repeats, as :func:`stack_indices` does for recorded episodes.
    """

    def __init__(self, d: int, shapes: dict[str, tuple[tuple[int, ...], Any]]) -> None:
        self.d = int(d)
        self.shapes = dict(shapes)

    def init_state(self, batch: int) -> dict[str, np.ndarray]:
        state = {f"hist_{k}": np.zeros((batch, self.d, *shape), dtype=dtype) for k, (shape, dtype) in self.shapes.items()}
        state["hist_count"] = np.zeros(batch, dtype=np.int64)
        return state

    def push(self, obs: Obs, state: dict[str, np.ndarray]) -> tuple[Obs, dict[str, np.ndarray]]:
        """One frame per episode in; ``((B, d, ...) stacks, new history state)`` out."""
        fresh = state["hist_count"] == 0
        stacks: dict[str, np.ndarray] = {}
        for key in self.shapes:
            frame = np.asarray(obs[key])
            hist = np.concatenate([state[f"hist_{key}"][:, 1:], frame[:, None]], axis=1)
            if fresh.any():
                hist[fresh] = frame[fresh][:, None]
            stacks[key] = hist
        new = {f"hist_{k}": v for k, v in stacks.items()}
        new["hist_count"] = state["hist_count"] + 1
        return stacks, new


def available_features() -> list[str]:
    """Names of the registered features (entry points of the ``stagegym.features`` group)."""
    from stagegym import plugins

    return list(plugins.available("features"))


def feature_class(name: str) -> type[Feature]:
    """The Feature class registered as ``name`` (the ``stagegym.features`` entry points, built-ins included)."""
    from stagegym import plugins

    try:
        return plugins.load("features", name)
    except plugins.PluginError as exc:
        raise KeyError(str(exc)) from exc


def make_feature(name: str, **kwargs: Any) -> Feature:
    """Build a feature by registry name (``hog``, ``depth``, ``cnn``, ``tcn``) with its kwargs."""
    cls = feature_class(name)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise TypeError(f"feature {name!r}: {exc}; see {cls.__module__}.{cls.__name__} for its options.") from exc


def feature_from_state(config: dict[str, Any], arrays: dict[str, np.ndarray]) -> Feature:
    """Rebuild a feature from :meth:`Feature.state` output."""
    feat = make_feature(config["name"], **config.get("kwargs", {}))
    feat.load_arrays(arrays)
    return feat


__all__ = ["available_features", "Feature", "FrameHistory", "Obs", "feature_class", "feature_from_state", "make_feature", "stack_indices"]
