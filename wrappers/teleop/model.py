"""The teleop-replay model: DCAE + TDNN online generation as a stateless reward model.

Each observation becomes a *row*: the DCAE's features of the head-camera frame and the 14 motor signals
(the state's first terms), standardised with the demonstrations' statistics. The reward state holds the
TDNN's window of the latest rows, the prediction made for the current step and the last progress
estimate, so :meth:`TeleopModel.score` is a pure function of ``(observations, state)``: a planner scores
candidates from copies of the live state, and the live episode's window is untouched.

Online generation (the cloth-folding paper, Fig. 4): the window slides by one row per observation; the
TDNN's input is the window with a new row holding copies of the newest row's values (the last executed
motion, and its image features), and the TDNN's reconstruction of that row is the next step's prediction.
With ``predictions=2`` (the speed-up mode, on demonstrations subsampled by ``stride=2``) the prediction is
slid in and predicted from once more, and the second one is executed.

The reward has two terms: ``imitation``, minus the squared error between the row observed now and the
row predicted for it one step earlier (motor signals plus image features, standardised units); and
``progress``, potential-based shaping ``gamma * Phi' - Phi`` on ``Phi``, the mean demonstrated progress
``t / T`` of the ``neighbours`` demonstration rows nearest the observed one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from stagegym.contracts import RewardModel, RewardOutput, RewardState
from stagegym.wrappers.model_file import FittedOn
from stagegym.wrappers.teleop.config import MOTORS, TeleopConfig
from stagegym.wrappers.teleop.nets import DCAE, make_tdnn
from stagegym.wrappers.teleop import train


class TeleopModel(RewardModel):
    """DCAE + TDNN fitted on demonstrations; see the module docstring for its state and reward."""

    name: ClassVar[str] = "teleop-replay"
    obs_keys = ("pixels", "state")

    def __init__(self, config: TeleopConfig | None = None) -> None:
        self.config = config if config is not None else TeleopConfig()
        self.config.validate()
        self.dcae = DCAE(self.config).eval()
        self.tdnn = make_tdnn(self.config).eval()
        #: standardisation of a row: mean and std of the features, then of the motor signals
        self.mean = np.zeros(self.config.row, np.float32)
        self.std = np.ones(self.config.row, np.float32)
        #: demonstration rows (standardised) and their progress, for the progress estimate
        self.reference = np.zeros((0, self.config.row), np.float32)
        self.reference_progress = np.zeros(0, np.float32)
        self.fitted_on: FittedOn | None = None
        self.seeds: list[list[int]] | None = None
        self.losses: dict[str, list[float]] = {"dcae": [], "tdnn": []}

    # ------------------------------------------------------------------ contract
    @property
    def env_id(self) -> str | None:
        return self.fitted_on.env_id if self.fitted_on is not None else None

    @property
    def train_seeds(self) -> list[list[int]] | None:
        return self.seeds

    @property
    def fitted(self) -> bool:
        return self.fitted_on is not None

    def env_kwargs(self) -> dict[str, Any]:
        """The demonstrations' camera and image size (the frames come from the observation or, for an env that
        observes states, from its observation camera; the motor signals from the state)."""
        return self.fitted_on.image_kwargs() if self.fitted_on is not None else {}

    def init_state(self, batch: int = 1) -> RewardState:
        b, c = int(batch), self.config
        return {
            "window": np.zeros((b, c.window, c.row), np.float32),
            "predicted": np.full((b, c.row), np.nan, np.float32),
            "potential": np.zeros(b, np.float64),
            "started": np.zeros(b, np.bool_),
        }

    def score(self, observations: dict[str, np.ndarray], state: RewardState) -> tuple[RewardOutput, RewardState]:
        self._need_fitted()
        c = self.config
        started = np.asarray(state["started"], dtype=bool)
        rows = self.rows(observations)
        if len(rows) != len(started):
            raise ValueError(f"teleop-replay: {len(rows)} observations for a reward state of {len(started)} episodes.")
        window = self.slide(np.asarray(state["window"], np.float32), rows, started)
        predicted = np.asarray(state["predicted"], np.float32)
        err_motor = np.where(started, ((rows[:, -MOTORS:] - predicted[:, -MOTORS:]) ** 2).mean(axis=1), 0.0)
        err_feature = np.where(started, ((rows[:, :-MOTORS] - predicted[:, :-MOTORS]) ** 2).mean(axis=1), 0.0)
        imitation = -(err_motor + err_feature)
        phi = self.progress(rows)
        progress = np.where(started, c.gamma * phi - np.asarray(state["potential"], np.float64), 0.0)
        nxt, window = self.generate(window)
        reward = c.w_imitation * imitation + c.w_progress * progress
        out = RewardOutput(
            reward=reward.astype(np.float64),
            potential=phi,
            extras={"imitation": imitation, "progress": progress, "motor_error": err_motor, "command": self.motors(nxt)},
        )
        new_state = {"window": window, "predicted": nxt, "potential": phi, "started": np.ones_like(started)}
        return out, new_state

    # ------------------------------------------------------------------ online generation
    def rows(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        """Standardised rows ``(B, row)`` of a batch of observations (``pixels`` and ``state``)."""
        pixels, state = np.asarray(observations["pixels"]), np.asarray(observations["state"])
        if pixels.ndim != 4 or state.ndim != 2 or len(pixels) != len(state) or state.shape[1] < MOTORS:
            raise ValueError(
                f"teleop-replay scores batches of uint8 frames (B, H, W, 3) and states (B, >= {MOTORS}); got {pixels.shape} and {state.shape}."
            )
        features = train.encode(self.dcae, train.resize(pixels, self.config.size))
        return self.standardise(features, state[:, :MOTORS])

    def standardise(self, features: np.ndarray, motors: np.ndarray) -> np.ndarray:
        return ((np.concatenate([features, motors], axis=1) - self.mean) / self.std).astype(np.float32)

    def motors(self, rows: np.ndarray) -> np.ndarray:
        """The motor signals (physical units) of standardised rows."""
        return (rows[:, -MOTORS:] * self.std[-MOTORS:] + self.mean[-MOTORS:]).astype(np.float64)

    @staticmethod
    def slide(window: np.ndarray, rows: np.ndarray, started: np.ndarray) -> np.ndarray:
        """The window with ``rows`` appended as the newest (oldest dropped); a fresh episode's window is its
        first row repeated (demonstrations start at rest in the home pose)."""
        slid = np.concatenate([window[:, 1:], rows[:, None]], axis=1)
        fresh = np.repeat(rows[:, None], window.shape[1], axis=1)
        return np.where(started[:, None, None], slid, fresh).astype(np.float32)

    @torch.no_grad()
    def predict(self, window: np.ndarray) -> np.ndarray:
        """The next row ``(B, row)`` after each window: the TDNN's reconstruction of a new newest row that
        holds copies of the current newest one (the last executed motion). With ``horizon`` H above 1 the
        input ends with H such copies and the first of the H future rows reconstructed is the next row."""
        h = self.config.horizon
        inp = np.concatenate([window[:, h:], np.repeat(window[:, -1:], h, axis=1)], axis=1)
        return self.tdnn(torch.as_tensor(inp)).numpy()[:, -h].astype(np.float32)

    def generate(self, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(next row, window)``: ``predictions`` steps ahead, each intermediate prediction slid into the window."""
        nxt = self.predict(window)
        for _ in range(self.config.predictions - 1):
            window = self.slide(window, nxt, np.ones(len(window), bool))
            nxt = self.predict(window)
        return nxt, window

    def progress(self, rows: np.ndarray) -> np.ndarray:
        """Demonstrated progress (0 to 1) of the ``neighbours`` demonstration rows nearest each row."""
        ref = self.reference
        k = min(self.config.neighbours, len(ref))
        d = ((rows[:, None, :] - ref[None]) ** 2).sum(axis=2)
        near = np.argpartition(d, k - 1, axis=1)[:, :k]
        return self.reference_progress[near].mean(axis=1).astype(np.float64)

    # ------------------------------------------------------------------ fitting
    def fit(self, dataset: Any, dcae_from: TeleopModel | None = None, row_weights: np.ndarray | None = None) -> TeleopModel:
        """Train the DCAE on the demonstrations' frames, then the TDNN on their windows (see :mod:`.train`).

        ``dcae_from``: a fitted model whose DCAE is kept instead of training one (its image settings must be
        this config's), so TDNN settings are compared on the same image features; only the TDNN is trained.
        ``row_weights``: one weight per frame of the expert episodes, in order; a TDNN window is drawn in
        proportion to the weight of the first row it predicts (0: a demonstrated mistake, seen as input only)."""
        c = self.config
        seq = train.sequences(dataset, c)
        if dcae_from is not None:
            dcae_from._need_fitted()
            keys = ("size", "channels", "hidden", "features")
            differ = [k for k in keys if getattr(dcae_from.config, k) != getattr(c, k)]
            if differ:
                raise ValueError(f"teleop-replay: dcae_from's DCAE has other settings ({differ}) than this config's.")
            self.dcae, self.losses["dcae"] = dcae_from.dcae, list(dcae_from.losses["dcae"])
        else:
            self.dcae, self.losses["dcae"] = train.train_dcae(c, seq.frames)
        plain = train.encode(self.dcae, seq.frames)
        self.mean = np.concatenate([plain.mean(0), seq.motors.mean(0)]).astype(np.float32)
        self.std = np.maximum(np.concatenate([plain.std(0), seq.motors.std(0)]), 1e-3).astype(np.float32)
        versions = [plain] + ([train.encode(self.dcae, seq.frames, c.colour_jitter, c.seed + 10)] if c.colour_jitter > 0 else [])
        spans = seq.spans()
        wins = [train.windows(self.standardise(f, seq.motors), spans, c) for f in versions]
        weights = None
        if row_weights is not None:
            row_weights = np.asarray(row_weights, dtype=np.float32)
            if row_weights.shape != (len(seq.motors),):
                raise ValueError(f"teleop-replay: row_weights must hold one weight per expert frame ({len(seq.motors)}); got shape {row_weights.shape}.")
            weights = train.windows(row_weights[:, None], spans, c)[:, -c.horizon, 0]
        self.tdnn, self.losses["tdnn"] = train.train_tdnn(c, wins, weights)
        self.reference = self.standardise(plain, seq.motors)
        self.reference_progress = seq.progress
        meta = dataset.meta
        self.fitted_on = FittedOn(meta.env_id, int(meta.width), int(meta.height), meta.camera)
        self.fitted_on.camera = self.fitted_on.image_kwargs().get("camera")
        self.seeds = dataset.expert().seed_ranges
        return self

    def _need_fitted(self) -> None:
        if not self.fitted:
            raise RuntimeError("the teleop-replay model is not fitted: call fit(dataset) or TeleopModel.load(path).")

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        from stagegym.wrappers.teleop.files import save_model

        self._need_fitted()
        save_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> TeleopModel:
        from stagegym.wrappers.teleop.files import load_model

        return load_model(cls, path)


__all__ = ["TeleopModel"]
