"""The stage-terminal reward model (see the package docstring): a feature, a stage classifier and a
terminal classifier, scored as a pure function of a batch of observations and their reward states."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from stagegym.contracts import RewardModel, RewardOutput, RewardState
from stagegym.wrappers.features import Feature, FrameHistory, make_feature, stack_indices
from stagegym.wrappers.features.select import ZScoreSelector
from stagegym.wrappers.stage_terminal.config import StageTerminalConfig
from stagegym.wrappers.stage_terminal.filter import StageFilter
from stagegym.wrappers.stage_terminal.heads import ClassifierHead, ProgressHead, blas_limit
from stagegym.wrappers.stage_terminal.siamese import SiameseTerminal

#: channels of each image observation key (the frame history allocates its arrays from them)
_CHANNELS = {"pixels": (3, np.uint8), "depth": (1, np.float32)}


class StageTerminalModel(RewardModel):
    """Stage classifier + terminal classifier over one visual feature; see the package docstring.

    ``score(observations, state)`` scores a batch of independent observations, observation ``i``
    continuing the episode of ``state`` row ``i`` (frame stacks, smoothing and stage order live in the
    state; :meth:`init_state` starts episodes). ``score_episode`` scores a whole recorded episode.
    """

    name = "stage-terminal"

    def __init__(self, config: StageTerminalConfig | None = None, **kwargs: Any) -> None:
        if config is not None and kwargs:
            raise TypeError("pass either a StageTerminalConfig or keyword options, not both")
        self.config = config if config is not None else StageTerminalConfig(**kwargs)
        self.feature: Feature = make_feature(self.config.feature, **self.config.feature_kwargs)
        self.meta: dict[str, Any] = {}
        self.num_stages = 0
        self.select_stage: ZScoreSelector | None = None
        self.select_terminal: ZScoreSelector | None = None
        self.stage_head: ClassifierHead | None = None
        #: the stage classifier on the robot's state terms alone (``proprio_head``), else None
        self.proprio_stage_head: ClassifierHead | None = None
        self.terminal_head: ClassifierHead | None = None
        self.progress_head: ProgressHead | None = None
        self.siamese: SiameseTerminal | None = None
        self.terminal_constant: float | None = None
        self.perceptual_mean: np.ndarray | None = None
        self.perceptual_std: np.ndarray | None = None
        self.fit_seconds: dict[str, float] = {}
        self.feature_external = False

    # ------------------------------------------------------------------ what it needs
    @property
    def fitted(self) -> bool:
        return self.stage_head is not None

    @property
    def history_len(self) -> int:
        """Frames per sample the feature or the Siamese terminal looks at (1: the current frame)."""
        return max(self.feature.stack, self.config.siamese_stack if self.config.terminal == "siamese" else 1)

    @property
    def obs_keys(self) -> tuple[str, ...]:  # type: ignore[override]
        keys = set(self.feature.inputs)
        if self.config.terminal == "siamese":
            keys.add("pixels")
        if self.config.proprio:
            keys.add("state")
        return tuple(sorted(keys))

    @property
    def proprio_dim(self) -> int:
        """Leading terms of the state observation (the robot's own) appended to the features; 0: none."""
        return int(self.meta.get("proprio_dim") or 0)

    @property
    def env_id(self) -> str | None:
        return self.meta.get("env_id")

    def env_kwargs(self) -> dict[str, Any]:
        return required_env_kwargs(self.meta, self.obs_keys)

    @property
    def train_seeds(self) -> list[list[int]] | None:
        seeds = self.meta.get("train_seeds")
        return [list(map(int, r)) for r in seeds] if seeds else None

    # ------------------------------------------------------------------ fitting
    def fit(self, dataset: Any, *, base_features: np.ndarray | None = None, feature_fitted: bool = False) -> StageTerminalModel:
        """Fit on a :class:`stagegym.data.Dataset` (or a path to one).

        ``base_features`` (rows aligned with ``dataset.frames()``) skips recomputing a fixed feature,
        as cross-validation does; it is ignored for trainable features, which train on this dataset,
        unless ``feature_fitted`` says they were computed by one already trained on exactly these
        episodes (cross-validation shares one TCN per fold among the classifiers that way; the model's
        own ``feature`` then stays untrained, so such a model is for evaluation, not for saving).
        """
        from stagegym.data import Dataset, check_state_layout, load

        ds: Dataset = load(dataset) if isinstance(dataset, (str, Path)) else dataset
        if self.config.train_kinds is not None:
            keep = [i for i, ep in enumerate(ds.episodes) if ep.kind in self.config.train_kinds]
            if base_features is not None:
                base_features = rows_of(ds, keep, base_features)
            ds = ds.select(keep)
        if not ds.episodes:
            raise ValueError("no episodes to fit on (check train_kinds and the dataset)")
        cfg = self.config
        self.meta = {
            "env_id": ds.meta.env_id, "width": ds.meta.width, "height": ds.meta.height, "camera": ds.meta.camera,
            "stage_names": list(ds.meta.stage_names), "env_kwargs": ds.meta.env_kwargs,
            "train_seeds": ds.seed_ranges,  # evaluation refuses data from these seeds (not held out)
            "proprio_dim": _proprio_dim(ds.meta.env_id) if cfg.proprio else 0,
        }  # fmt: skip
        self.num_stages = s = ds.meta.num_stages
        frames = ds.frames(keys=self.obs_keys)
        if cfg.proprio and frames.obs.get("state") is None:
            raise ValueError("proprio=True fits on the demonstrations' state observations; load the dataset with its states (load(path), not load_state=False).")
        if cfg.proprio:
            check_state_layout(ds)
        y_stage = frames.stage_class(s)
        y_term = frames.terminal.astype(np.int64)
        t0 = time.perf_counter()
        if self.feature.trainable and not feature_fitted:
            self.feature.fit(frames.obs, y_stage, frames.episode)
            base_features = None
        if feature_fitted and base_features is None:
            raise ValueError("feature_fitted=True needs base_features")
        feats = base_features if base_features is not None else self.feature.transform_sequence(frames.obs, frames.episode)
        if len(feats) != len(frames):
            raise ValueError(f"base_features has {len(feats)} rows for {len(frames)} frames")
        t1 = time.perf_counter()
        visual = self._select(feats, y_stage, "stage")
        xs = self._with_proprio(visual, frames.obs)
        self.proprio_stage_head = None
        if cfg.proprio_head:
            self.stage_head = ClassifierHead.fit(cfg.classifier, visual, y_stage, s, cfg)
            self.proprio_stage_head = ClassifierHead.fit(cfg.classifier, xs[:, visual.shape[1] :], y_stage, s, cfg)
        else:
            self.stage_head = ClassifierHead.fit(cfg.classifier, xs, y_stage, s, cfg)
        mean = np.zeros((s, xs.shape[1]))
        std = np.ones((s, xs.shape[1]))
        floor = 1e-3 * (xs.std(0) + 1e-6)
        for k in range(s):
            rows = xs[y_stage == k]
            if len(rows):
                mean[k], std[k] = rows.mean(0), np.maximum(rows.std(0), floor)
        self.perceptual_mean, self.perceptual_std = mean, std
        self.progress_head = None
        if cfg.progress_head:
            self.progress_head = self._fit_progress(ds, xs)
        t2 = time.perf_counter()
        self.terminal_head, self.siamese, self.terminal_constant = None, None, None
        if y_term.min() == y_term.max():
            self.terminal_constant = float(y_term[0])  # no successful (or no unfinished) frames to learn from
        elif cfg.terminal == "siamese":
            self.siamese = SiameseTerminal(stack=cfg.siamese_stack, steps=cfg.siamese_steps, seed=cfg.seed)
            self.siamese.fit(frames.obs["pixels"], frames.terminal, frames.episode)
        else:
            xt = self._with_proprio(self._select(feats, y_term, "terminal"), frames.obs)
            self.terminal_head = ClassifierHead.fit(cfg.terminal, xt, y_term, 2, cfg, binary=True)
        t3 = time.perf_counter()
        self.fit_seconds = {"feature": t1 - t0, "stage": t2 - t1, "terminal": t3 - t2}
        self.feature_external = bool(feature_fitted and self.feature.trainable)
        return self

    def _fit_progress(self, ds: Any, xs: np.ndarray) -> ProgressHead | None:
        """The within-stage progress regressor, on the frames of successful expert episodes (the only
        ones whose stages have a known end); None when the dataset has none."""
        bounds = np.cumsum([0] + [ep.num_frames for ep in ds.episodes])
        rows, labels = [], []
        for i, ep in enumerate(ds.episodes):
            if ep.is_expert and ep.success:
                rows.append(np.arange(bounds[i], bounds[i + 1]))
                labels.append(ep.within_stage_progress)
        if not rows:
            return None
        return ProgressHead.fit(self.config.classifier, xs[np.concatenate(rows)], np.concatenate(labels), self.config)

    def _with_proprio(self, x: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray:
        """``x`` with the robot's own state terms appended (the ``proprio`` option), else ``x``."""
        d = self.proprio_dim
        if not d:
            return x
        state = obs.get("state")
        if state is None:
            raise KeyError("this stage-terminal model also reads the robot's state (proprio=True); make the env with obs_mode='pixels+state'.")
        return np.concatenate([x, np.asarray(state, dtype=np.float64)[:, :d]], axis=1)

    def _select(self, feats: np.ndarray, labels: np.ndarray, which: str) -> np.ndarray:
        sel = None
        if self.config.select_k and len(np.unique(labels)) > 1:
            sel = ZScoreSelector(self.config.select_k).fit(feats, labels)
        setattr(self, f"select_{which}", sel)
        return sel.transform(feats) if sel is not None else feats

    # ------------------------------------------------------------------ scoring
    def _history(self) -> FrameHistory:
        h, w = int(self.meta.get("height", 64)), int(self.meta.get("width", 64))
        shapes = {k: ((h, w, _CHANNELS[k][0]), _CHANNELS[k][1]) for k in self.obs_keys if k in _CHANNELS}
        return FrameHistory(self.history_len, shapes)

    def _filter(self, config: StageTerminalConfig | None = None) -> StageFilter:
        cfg = config or self.config
        return StageFilter(max(self.num_stages, 1), cfg.smoothing, cfg.monotone, cfg.hysteresis, cfg.hmm_advance, cfg.hmm_floor)

    def init_state(self, batch: int = 1) -> RewardState:
        state = reward_state(self._filter(), batch)
        if self.history_len > 1:
            state.update(self._history().init_state(batch))
        return state

    def set_options(self, **options: Any) -> StageTerminalModel:
        """Change how the fitted model scores (weights, reward kind, smoothing, stage order); states
        made before a change of ``smoothing``, ``hysteresis`` or ``hmm_advance`` no longer fit (call init_state again)."""
        unknown = sorted(set(options) - set(StageTerminalConfig.RUNTIME))
        if unknown:
            raise TypeError(f"unknown stage-terminal options {unknown}; these can be set on a fitted model: {list(StageTerminalConfig.RUNTIME)}")
        self.config = replace(self.config, **options)
        return self

    def _as_obs(self, observations: Any) -> dict[str, np.ndarray]:
        obs = dict(observations) if isinstance(observations, dict) else {"pixels": np.asarray(observations)}
        self.feature.check_obs(obs)
        if "pixels" in self.obs_keys and "pixels" not in obs:
            raise KeyError("the Siamese terminal classifier needs the 'pixels' observation; make the env with obs_mode='pixels' or 'pixels+state'.")
        if "state" in self.obs_keys and "state" not in obs:
            raise KeyError("this stage-terminal model also reads the robot's state (proprio=True); make the env with obs_mode='pixels+state'.")
        out = {k: np.asarray(obs[k]) for k in self.obs_keys}
        for key, arr in out.items():
            if key == "state":
                if arr.ndim != 2 or arr.shape[1] < self.proprio_dim:
                    raise ValueError(f"state must be batched (B, {self.proprio_dim} or more); got shape {arr.shape}")
                continue
            if arr.ndim != 4:
                raise ValueError(f"{key} must be batched (B, H, W, C); got shape {arr.shape} (add a leading batch axis)")
            if self.meta and arr.shape[1:3] != (self.meta["height"], self.meta["width"]):
                raise ValueError(
                    f"the model was fitted on {self.meta['width']}x{self.meta['height']} frames; got {key} of "
                    f"{arr.shape[2]}x{arr.shape[1]}. Make the env with width={self.meta['width']}, height={self.meta['height']}."
                )
        return out

    def probabilities(self, observations: Any, state: RewardState) -> tuple[np.ndarray, np.ndarray, np.ndarray, RewardState]:
        """Stage probabilities ``(B, S)``, terminal probabilities ``(B,)``, the selected stage features
        ``(B, D')`` of a batch of observations, and the state with their frames pushed (nothing else changes)."""
        if not self.fitted:
            raise RuntimeError("the model is not fitted: call fit(dataset) or StageTerminalModel.load(path)")
        obs = self._as_obs(observations)
        new_state = dict(state)
        stacks = None
        if self.history_len > 1:
            stacks, hist = self._history().push(obs, state)
            new_state.update(hist)
        if self.feature.stack > 1:
            fin = {k: stacks[k][:, -self.feature.stack :] for k in self.feature.inputs}
        else:
            fin = {k: obs[k] for k in self.feature.inputs}
        feats = self.feature.transform(fin)
        p_stage, p_term = self._heads(feats, obs, stacks if stacks is not None else obs)
        return p_stage, p_term, self._sel(feats, self.select_stage, obs), new_state

    def _sel(self, feats: np.ndarray, sel: ZScoreSelector | None, obs: dict[str, np.ndarray]) -> np.ndarray:
        """What a head reads: the selected features, then the robot's state terms (``proprio``)."""
        return self._with_proprio(sel.transform(feats) if sel is not None else feats, obs)

    def _stage_proba(self, feats: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Stage probabilities: the stage classifier's, or with ``proprio_head`` the fused visual and state ones."""
        if self.proprio_stage_head is None:
            return self.stage_head.predict_proba(self._sel(feats, self.select_stage, obs))
        visual = self.select_stage.transform(feats) if self.select_stage is not None else feats
        state = self._with_proprio(visual[:, :0], obs)
        return fuse_probabilities(self.stage_head.predict_proba(visual), self.proprio_stage_head.predict_proba(state))

    def _heads(self, feats: np.ndarray, obs: dict[str, np.ndarray], obs_or_stacks: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        p_stage = self._stage_proba(feats, obs)
        if self.terminal_constant is not None:
            p_term = np.full(len(feats), self.terminal_constant)
        elif self.siamese is not None:
            px = obs_or_stacks["pixels"]
            p_term = self.siamese.predict_proba(px[:, -self.siamese.stack :])[:, 1]
        else:
            p_term = self.terminal_head.predict_proba(self._sel(feats, self.select_terminal, obs))[:, 1]
        return p_stage, p_term

    def score(self, observations: Any, state: RewardState) -> tuple[RewardOutput, RewardState]:
        with blas_limit(self.config.blas_threads):
            p_stage, p_term, xs, new_state = self.probabilities(observations, state)
            out, filt = self._rewards(p_stage, p_term, xs, self._filter(), state)
        new_state.update(filt)
        return out, new_state

    def _rewards(self, p_stage: np.ndarray, p_term: np.ndarray, xs: np.ndarray, filt: StageFilter, state: RewardState,
                 config: StageTerminalConfig | None = None, progress: np.ndarray | None = None) -> tuple[RewardOutput, RewardState]:  # fmt: skip
        """Rewards of one frame per episode from raw probabilities, through the stage filter (``progress``: the
        progress head's output for ``xs`` if already computed; it depends on the frame alone)."""
        cfg, s = config or self.config, self.num_stages
        stage, smooth, new_state = filt.step(p_stage, state)
        value = smooth @ np.arange(s) if cfg.stage_reward == "expected" else stage.astype(np.float64)
        if cfg.monotone:
            value = np.maximum(value, stage.astype(np.float64))
        stage_reward = value / max(s - 1, 1)
        terminal_reward = (p_term >= 0.5).astype(np.float64) if cfg.terminal_reward == "hard" else p_term.astype(np.float64)
        d = (((xs - self.perceptual_mean[stage]) / self.perceptual_std[stage]) ** 2).mean(1)
        perceptual = np.exp2(stage - (s - 1)) * np.exp(-0.5 * d)
        if progress is None:
            progress = self.progress_head.predict(xs) if self.progress_head is not None else np.zeros(len(xs))
        phi = (value + progress + terminal_reward) / (s + 1)
        first = state["filter_count"] == 0  # the reset frame: nothing done yet, nothing to pay
        new_state["potential_prev"] = phi
        potential = phi
        if cfg.reward == "potential":
            reward = np.where(first, 0.0, cfg.gamma * phi - state["potential_prev"])
        elif cfg.reward == "cumulative":
            reward = cfg.w_stage * stage_reward + cfg.w_terminal * terminal_reward
        else:
            reward = potential = perceptual
        extras = {
            "stage_raw": p_stage.argmax(1), "terminal_prob": p_term, "terminal": p_term >= 0.5, "progress": progress,
            "stage_reward": stage_reward, "terminal_reward": terminal_reward, "perceptual": perceptual,
        }  # fmt: skip
        out = RewardOutput(reward=reward.astype(np.float64), stage=stage, potential=potential.astype(np.float64), extras=extras)
        return out, new_state

    def score_episode(self, observations: Any) -> RewardOutput:
        """Rewards of one whole episode (``(T, ...)`` observations) from a fresh state, features batched.

        The same numbers as scoring its frames one by one through :meth:`score` from :meth:`init_state`.
        """
        obs = self._as_obs(observations)
        n = len(next(iter(obs.values())))
        pred = self.predict_frames(obs, np.zeros(n, dtype=np.int64))
        return self.rewards_from_probabilities(pred["p_stage"], pred["p_terminal"], pred["features"])

    # ------------------------------------------------------------------ offline prediction for evaluation
    def predict_frames(self, frames_obs: dict[str, np.ndarray], episodes: np.ndarray, base_features: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Per-frame raw probabilities of concatenated episodes (no filter): ``p_stage``, ``p_terminal``, ``features``."""
        feats = base_features if base_features is not None else self.feature.transform_sequence(frames_obs, episodes)
        if self.siamese is not None:
            idx = stack_indices(episodes, self.siamese.stack)
            p_term = np.concatenate([self.siamese.predict_proba(frames_obs["pixels"][idx[i : i + 256]])[:, 1] for i in range(0, len(idx), 256)])
            p_stage = self._stage_proba(feats, frames_obs)
        else:
            p_stage, p_term = self._heads(feats, frames_obs, frames_obs)
        return {"p_stage": p_stage, "p_terminal": p_term, "features": self._sel(feats, self.select_stage, frames_obs)}

    def rewards_from_probabilities(self, p_stage: np.ndarray, p_term: np.ndarray, xs: np.ndarray, **options: Any) -> RewardOutput:
        """The reward of one episode's frames from their raw probabilities, with this model's options
        (or ``options`` overriding smoothing / monotone / hysteresis / weights)."""
        cfg = replace(self.config, **options) if options else self.config
        filt = self._filter(cfg)
        state = reward_state(filt, 1)
        outs = []
        # the progress head reads each frame alone: one batched call, not one per frame (the filter is sequential)
        progress = self.progress_head.predict(xs) if self.progress_head is not None and len(xs) else np.zeros(len(xs))
        for t in range(len(p_stage)):
            out, state = self._rewards(p_stage[t : t + 1], p_term[t : t + 1], xs[t : t + 1], filt, state, cfg, progress[t : t + 1])
            outs.append(out)
        if not outs:
            return RewardOutput(reward=np.zeros(0), stage=np.zeros(0, dtype=np.int64), potential=np.zeros(0))
        return RewardOutput(
            reward=np.concatenate([o.reward for o in outs]),
            stage=np.concatenate([o.stage for o in outs]),
            potential=np.concatenate([o.potential for o in outs]),
            extras={k: np.concatenate([o.extras[k] for o in outs]) for k in outs[0].extras},
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write one zip: ``model.json`` (config + metadata), ``arrays.safetensors``, ``*.skops``."""
        from stagegym.wrappers.stage_terminal.files import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> StageTerminalModel:
        """Read a model written by :meth:`save`; nothing in the file runs (JSON, safetensors, skops with a trust list)."""
        from stagegym.wrappers.stage_terminal.files import load_model

        return load_model(cls, path)


#: added to each probability before fusing, so one classifier's zero does not veto a stage the other is sure of
FUSE_EPS = 1e-3


def fuse_probabilities(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The normalised geometric mean of two classifiers' probabilities ``(B, S)`` (each plus :data:`FUSE_EPS`)."""
    g = np.sqrt((np.asarray(a, dtype=np.float64) + FUSE_EPS) * (np.asarray(b, dtype=np.float64) + FUSE_EPS))
    return g / g.sum(axis=1, keepdims=True)


def reward_state(filt: StageFilter, batch: int) -> RewardState:
    """A fresh episode's state: the stage filter's plus the previous frame's potential (potential form)."""
    state = filt.init_state(batch)
    state["potential_prev"] = np.zeros(batch)
    return state


def required_env_kwargs(meta: dict[str, Any], obs_keys: Sequence[str]) -> dict[str, Any]:
    """Image size and camera of the training data; reading depth also needs a depth observation
    (``obs_mode="pixels+state"`` with ``depth=True``). Pixels alone come from any obs mode."""
    if not meta:
        return {}
    out: dict[str, Any] = {"width": int(meta["width"]), "height": int(meta["height"])}
    if meta.get("camera"):
        out["camera"] = meta["camera"]
    if "depth" in obs_keys:
        out.update(obs_mode="pixels+state", depth=True)
    elif "state" in obs_keys:
        out["obs_mode"] = "pixels+state"
    return out


def _proprio_dim(env_id: str) -> int:
    from stagegym.envs.registry import proprio_dim

    d = proprio_dim(env_id)
    if not d:
        raise ValueError(f"{env_id} does not say which state terms are the robot's own (proprio_dim); fit with proprio=False.")
    return d


def rows_of(ds, positions: Sequence[int], rows: np.ndarray) -> np.ndarray:
    """The rows of ``rows`` (aligned with ``ds.frames()``) that belong to the episodes at ``positions``."""
    bounds = np.cumsum([0] + [ep.num_frames for ep in ds.episodes])
    if len(rows) != bounds[-1]:
        raise ValueError(f"base_features has {len(rows)} rows, the dataset {bounds[-1]} frames")
    return np.concatenate([rows[bounds[i] : bounds[i + 1]] for i in positions]) if len(positions) else rows[:0]
