"""The BODA reward model: stage classifiers for the per-step reward, the stage machine as reward state,
and BODA (action module AND environment-change module, or one of them for the ablations) as the judge."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from stagegym.contracts import RewardModel, RewardOutput, RewardState
from stagegym.wrappers.boda import machine
from stagegym.wrappers.boda.config import BODAConfig
from stagegym.wrappers.boda.modules import ActionModule, ChangeModule, StageClassifiers
from stagegym.wrappers.boda.samples import Queries, build_queries, instructions, median_stage_lengths, progress_targets, state_terms
from stagegym.wrappers.model_file import FittedOn


class BODAReward(RewardModel):
    """Stage-wise reward judged by BODA (see the package docstring). Observation only: it reads ``pixels``
    (and ``state`` with :attr:`BODAConfig.grip`, the gripper's terms for the change module, or
    :attr:`BODAConfig.proprio`, the arm's own terms for the stage classifiers).

    ``score`` is pure: the stage machine (:mod:`.machine`) lives in the reward state, so a planner scores
    candidates from copies of the live state. ``judge`` is BODA itself, for evaluation.
    """

    name: ClassVar[str] = "boda"

    def __init__(self, config: BODAConfig | None = None, **kwargs: Any) -> None:
        if config is not None and kwargs:
            raise TypeError("pass either a BODAConfig or keyword options, not both")
        self.config = config if config is not None else BODAConfig(**kwargs)
        self.classifiers: StageClassifiers | None = None
        self.action: ActionModule | None = None
        self.change: ChangeModule | None = None
        self.fitted_on: FittedOn | None = None
        #: the state terms the change module reads beside the frames (empty: images only)
        self.grip_terms: list[int] = []
        #: how many leading state terms (the arm's own) the stage classifiers read (0: images only)
        self.proprio_dim = 0
        self.stage_names: list[str] = []
        self.seeds: list[list[int]] = []
        self.fit_seconds: dict[str, float] = {}
        self.losses: dict[str, list[float]] = {}

    # ------------------------------------------------------------------ contract
    @property
    def num_stages(self) -> int:
        return len(self.stage_names)

    @property
    def env_id(self) -> str | None:
        return self.fitted_on.env_id if self.fitted_on is not None else None

    @property
    def train_seeds(self) -> list[list[int]] | None:
        return [list(r) for r in self.seeds] or None

    @property
    def reads_state(self) -> bool:
        """Whether scoring needs the state beside the frames (``grip`` or ``proprio``)."""
        return bool(self.grip_terms) or self.proprio_dim > 0

    @property
    def obs_keys(self) -> tuple[str, ...]:  # type: ignore[override]
        return ("pixels", "state") if self.reads_state else ("pixels",)

    def env_kwargs(self) -> dict[str, Any]:
        if self.fitted_on is None:
            return {}
        return {**self.fitted_on.image_kwargs(), **({"obs_mode": "pixels+state"} if self.reads_state else {})}

    def with_options(self, **options: Any) -> BODAReward:
        """This fitted model with run-time options changed (``variant``, ``alpha``, ``reward``, ...)."""
        unknown = sorted(set(options) - set(BODAConfig.RUNTIME))
        if unknown:
            raise TypeError(f"unknown BODA reward options {unknown}; the run-time ones are {list(BODAConfig.RUNTIME)}.")
        self.config = replace(self.config, **options)
        return self

    def _fitted(self) -> tuple[StageClassifiers, ActionModule, ChangeModule, FittedOn]:
        if self.classifiers is None or self.action is None or self.change is None or self.fitted_on is None:
            raise RuntimeError("the BODA reward model is not fitted: call fit(dataset) or BODAReward.load(path).")
        return self.classifiers, self.action, self.change, self.fitted_on

    def init_state(self, batch: int = 1) -> RewardState:
        fitted = self._fitted()[3]
        return machine.init_state(int(batch), fitted.height, fitted.width, len(self.grip_terms))

    def _states(self, observations: dict[str, np.ndarray], b: int) -> tuple[np.ndarray, np.ndarray | None]:
        """The gripper's state terms of each observation ``(B, G)`` (zero-width for an images-only change module)
        and the arm's own terms for the stage classifiers ``(B, proprio_dim)`` (None when they read images only)."""
        if not self.reads_state:
            return np.zeros((b, 0), np.float32), None
        state = observations.get("state")
        if state is None:
            raise ValueError("this BODA model reads state terms beside the frames (grip or proprio): make the env with obs_mode='pixels+state'.")
        state = np.asarray(state)
        need = max([*self.grip_terms, self.proprio_dim - 1]) + 1
        if state.ndim != 2 or len(state) != b or state.shape[1] < need:
            raise ValueError(f"the boda reward needs states (B={b}, >= {need} terms) beside the frames; got shape {state.shape}.")
        grips = state[:, self.grip_terms].astype(np.float32)
        return grips, (state[:, : self.proprio_dim].astype(np.float32) if self.proprio_dim else None)

    def score(self, observations: dict[str, np.ndarray], state: RewardState) -> tuple[RewardOutput, RewardState]:
        classifiers, _, _, fitted = self._fitted()
        pixels = np.asarray(observations["pixels"])
        b = len(np.asarray(state.get("stage", ())))
        if pixels.dtype != np.uint8 or pixels.shape != (b, fitted.height, fitted.width, 3):
            raise ValueError(
                f"the boda reward scores uint8 frames (B, {fitted.height}, {fitted.width}, 3), one per episode of the state "
                f"(B={b}); got {pixels.dtype} {pixels.shape}."
            )
        machine.check_state(state, b, fitted.height, fitted.width, len(self.grip_terms))
        grips, own = self._states(observations, b)
        cfg = self.config
        with _threads(cfg.threads):
            probs = classifiers(pixels, own)
            new, verdict, target = machine.step(probs, pixels, state, self.judge, cfg.alpha, grips)
        S = self.num_stages
        phi = machine.potential(new["stage"], new["mode"], probs, S)
        phi = np.where(new["stage"] >= S, 1.0, phi)
        fresh = np.asarray(state["fresh"], bool)
        if cfg.reward == "potential":
            reward = np.where(fresh, 0.0, cfg.gamma * phi - np.asarray(state["phi"]))
        else:
            c = probs[np.arange(b), target]
            reward = np.log(np.clip(c, 1e-6, 1.0)) + cfg.bonus * (verdict == machine.PASS)
        new["phi"] = phi
        extras = {"judge": verdict, "target": target, "mode": new["mode"].copy(), "c": probs[np.arange(b), target]}
        return RewardOutput(reward=reward.astype(np.float64), stage=new["stage"].copy(), potential=phi, extras=extras), new

    # ------------------------------------------------------------------ BODA
    def judge(self, start: np.ndarray, end: np.ndarray, stage: np.ndarray, start_grip: np.ndarray | None = None,
              end_grip: np.ndarray | None = None, modules: tuple[str, ...] | None = None) -> np.ndarray:  # fmt: skip
        """BODA's verdict on stage ends: ``stage[i]`` done between ``start[i]`` and ``end[i]``? (``start_grip`` /
        ``end_grip``: the gripper's terms then, for a model fitted with ``grip``.) The modules of the configured
        variant must all agree (``modules`` overrides the variant)."""
        _, action, change, _ = self._fitted()
        modules = modules if modules is not None else self.config.modules
        ok = np.ones(len(stage), bool)
        if "action" in modules:
            ok &= action.judge(end, stage)
        if "change" in modules:
            ok &= change.judge(start, end, stage, start_grip, end_grip)
        return ok

    # ------------------------------------------------------------------ fitting
    def fit(self, dataset: Any) -> BODAReward:
        """Fit on a :class:`stagegym.data.Dataset` (or a path to one): experts, mistake modes, random."""
        from stagegym.data import Dataset, load

        ds: Dataset = load(dataset) if isinstance(dataset, (str, Path)) else dataset
        cfg = self.config
        meta = ds.meta
        lengths = median_stage_lengths(ds)
        roles = {k.split(":", 1)[1]: cfg.role(k.split(":", 1)[1]) for k in ds.kinds() if k.startswith("mistake:")}
        self.grip_terms = _grip_terms(meta.env_id) if cfg.grip else []
        self.proprio_dim = _proprio_dim(meta.env_id) if cfg.proprio else 0
        train_ds, calib_ds = calibration_split(ds, cfg.calibration, cfg.seed)
        queries = build_queries(train_ds, lengths, roles, training=True, grip_terms=self.grip_terms)
        calib = build_queries(calib_ds, lengths, roles, training=True, grip_terms=self.grip_terms)
        inst = instructions(train_ds, cfg.spans, cfg.jitter, cfg.seed, self.grip_terms)
        common = {"batch": cfg.batch, "lr": cfg.lr, "seed": cfg.seed, "max_seconds": cfg.max_seconds}
        with _threads(cfg.threads):
            t0 = time.perf_counter()
            keep = [ep for ep in train_ds.episodes if ep.kind in cfg.classifier_kinds]
            if not keep:
                raise ValueError(f"no episodes of kinds {cfg.classifier_kinds} to fit the stage classifiers on ({ds.summary()}).")
            frames = np.concatenate([ep.pixels for ep in keep])
            done = np.concatenate([progress_targets(ep) if cfg.classifier_target == "progress" else ep.stages_done for ep in keep])
            states = None
            if self.proprio_dim:
                states = state_terms(train_ds.select([i for i, ep in enumerate(train_ds.episodes) if ep.kind in cfg.classifier_kinds]),
                                 range(self.proprio_dim))  # fmt: skip
            self.classifiers, self.losses["classifiers"] = StageClassifiers.fit(
                frames, done, steps=cfg.classifier_steps, balance=cfg.classifier_target == "done", states=states, **common
            )
            t1 = time.perf_counter()
            self.action, self.losses["action"] = ActionModule.fit(inst, queries, calib, dim=cfg.dim, margin=cfg.margin, steps=cfg.action_steps, **common)
            t2 = time.perf_counter()
            self.change, self.losses["change"] = ChangeModule.fit(
                inst, queries, calib, dim=cfg.dim, margin=cfg.margin, crop_top=cfg.crop_top, steps=cfg.change_steps,
                per_stage=cfg.stage_thresholds, **common,
            )  # fmt: skip
            t3 = time.perf_counter()
        self.fit_seconds = {"classifiers": t1 - t0, "action": t2 - t1, "change": t3 - t2}
        self.fitted_on = FittedOn(meta.env_id, int(meta.width), int(meta.height), meta.camera)
        self.fitted_on.camera = self.fitted_on.image_kwargs().get("camera")  # the name, never "the default"
        self.stage_names = list(meta.stage_names)
        self.seeds = [list(map(int, r)) for r in ds.seed_ranges]
        return self

    def queries(self, dataset: Any) -> Queries:
        """The stage-end queries of ``dataset`` (held-out episodes, for evaluation)."""
        from stagegym.data import load

        ds = load(dataset) if isinstance(dataset, (str, Path)) else dataset
        roles = {k.split(":", 1)[1]: self.config.role(k.split(":", 1)[1]) for k in ds.kinds() if k.startswith("mistake:")}
        return build_queries(ds, median_stage_lengths(ds), roles, grip_terms=self.grip_terms)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        from stagegym.wrappers.boda.files import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> BODAReward:
        from stagegym.wrappers.boda.files import load_model

        return load_model(cls, path)


def _proprio_dim(env_id: str) -> int:
    from stagegym.envs.registry import proprio_dim

    d = proprio_dim(env_id)
    if not d:
        raise ValueError(f"{env_id} does not say which state terms are the robot's own (proprio_dim); fit BODA with proprio=False.")
    return int(d)


def _grip_terms(env_id: str) -> list[int]:
    from stagegym.envs.registry import grip_terms

    terms = grip_terms(env_id)
    if not terms:
        raise ValueError(f"{env_id} does not say which state terms describe its gripper (grip_terms); fit BODA with grip=False.")
    return list(terms)


def calibration_split(ds: Any, share: float, seed: int) -> tuple[Any, Any]:
    """``(training, calibration)`` episodes: ``share`` of each kind (at least one, if the kind has two or
    more) goes to calibration; with ``share == 0`` both are the whole set."""
    if share <= 0:
        return ds, ds
    rng = np.random.default_rng(seed)
    calib: list[int] = []
    for kind in sorted(ds.kinds()):
        ids = [i for i, ep in enumerate(ds.episodes) if ep.kind == kind]
        n = min(max(int(round(share * len(ids))), 1), len(ids) - 1)
        calib += rng.choice(ids, size=n, replace=False).tolist() if n > 0 else []
    train = [i for i in range(len(ds.episodes)) if i not in set(calib)]
    return ds.select(train), ds.select(sorted(calib))


class _threads:
    """Run a block with ``n`` torch threads (None: leave the setting alone)."""

    def __init__(self, n: int | None) -> None:
        self.n, self.old = n, None

    def __enter__(self) -> None:
        if self.n is not None:
            self.old = torch.get_num_threads()
            torch.set_num_threads(int(self.n))

    def __exit__(self, *exc: Any) -> None:
        if self.old is not None:
            torch.set_num_threads(self.old)
