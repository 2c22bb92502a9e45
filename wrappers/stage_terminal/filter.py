"""Per-episode post-processing of stage probabilities (moving average, stage-order logic) as a pure
function of an explicit, batched state, so a planner can run it from copies of the live episode's."""

from __future__ import annotations

import numpy as np

from stagegym.contracts import RewardState


class StageFilter:
    """Moving average over ``smoothing`` frames; with ``monotone`` the stage never goes back and moves
    forward only once ``hysteresis`` consecutive frames all predict a later stage (to the smallest of them).

    The filter holds settings only; its memory is the state dict of :meth:`init_state`
    (``filter_probs`` (B, smoothing, S), ``filter_raw`` (B, hysteresis), ``filter_count`` (B,),
    ``filter_stage`` (B,)), threaded through :meth:`step`.
    """

    def __init__(self, num_stages: int, smoothing: int = 1, monotone: bool = False, hysteresis: int = 3) -> None:
        self.num_stages = int(num_stages)
        self.smoothing = int(smoothing)
        self.monotone = bool(monotone)
        self.hysteresis = int(hysteresis)

    def init_state(self, batch: int) -> RewardState:
        return {
            "filter_probs": np.zeros((batch, self.smoothing, self.num_stages)),
            "filter_raw": np.zeros((batch, self.hysteresis), dtype=np.int64),
            "filter_count": np.zeros(batch, dtype=np.int64),
            "filter_stage": np.zeros(batch, dtype=np.int64),
        }

    def step(self, probs: np.ndarray, state: RewardState) -> tuple[np.ndarray, np.ndarray, RewardState]:
        """One frame per episode: ``probs`` (B, S) -> (stage (B,), smoothed probabilities (B, S), new state)."""
        probs = np.asarray(probs, dtype=np.float64)
        window = np.concatenate([state["filter_probs"][:, 1:], probs[:, None]], axis=1)
        count = state["filter_count"] + 1
        # slots not yet filled in an episode are zeros, so the sum is over the frames it has seen
        smooth = window.sum(axis=1) / np.minimum(count, self.smoothing)[:, None]
        pred = smooth.argmax(axis=1)
        raw = np.concatenate([state["filter_raw"][:, 1:], pred[:, None]], axis=1)
        if self.monotone:
            later = raw.min(axis=1)
            move = (count >= self.hysteresis) & (later > state["filter_stage"])
            stage = np.where(move, later, state["filter_stage"])
        else:
            stage = pred
        new = {"filter_probs": window, "filter_raw": raw, "filter_count": count, "filter_stage": stage.astype(np.int64)}
        return stage.astype(np.int64), smooth, new

    def run(self, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A whole episode from a fresh state: ``(stages (T,), smoothed probabilities (T, S))``."""
        state = self.init_state(1)
        stages = np.zeros(len(probs), dtype=np.int64)
        smooth = np.zeros((len(probs), self.num_stages))
        for t, p in enumerate(np.asarray(probs, dtype=np.float64)):
            st, sm, state = self.step(p[None], state)
            stages[t], smooth[t] = st[0], sm[0]
        return stages, smooth
