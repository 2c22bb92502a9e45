"""Per-episode post-processing of stage probabilities (moving average, stage-order logic) as a pure
function of an explicit, batched state, so a planner can run it from copies of the live episode's."""

from __future__ import annotations

import numpy as np

from stagegym.contracts import RewardState


class StageFilter:
    """Moving average over ``smoothing`` frames; with ``monotone`` the stage never goes back and moves
    forward only once ``hysteresis`` consecutive frames all predict a later stage (to the smallest of them).

    With ``hmm_advance = a`` the (smoothed) probabilities are the evidence of a left-to-right hidden
    Markov chain over the stages, as the simulator counts them: every episode starts in stage 0, and
    from one frame to the next the stage stays (probability ``1 - a``) or moves on by one (``a``; the
    last stage keeps its own); it never goes back. The filter's probabilities are then the forward
    posterior ``b_t ∝ (b_{t-1} T) * ((1 - hmm_floor) p_t + hmm_floor / S)``: a stage is reached only
    through the stages before it, so a lone frame that looks like a later stage cannot jump there,
    and a stage once passed stays passed while frames look like an earlier one (an empty-handed
    drag after a grasp that was let go). ``hmm_floor`` keeps a classifier's zero from ruling a stage
    out for good. ``monotone`` still applies to the posterior's argmax.

    The filter holds settings only; its memory is the state dict of :meth:`init_state`
    (``filter_probs`` (B, smoothing, S), ``filter_raw`` (B, hysteresis), ``filter_count`` (B,),
    ``filter_stage`` (B,), and ``filter_belief`` (B, S) with ``hmm_advance``), threaded through :meth:`step`.
    """

    def __init__(self, num_stages: int, smoothing: int = 1, monotone: bool = False, hysteresis: int = 3,
                 hmm_advance: float | None = None, hmm_floor: float = 0.01) -> None:  # fmt: skip
        self.num_stages = int(num_stages)
        self.smoothing = int(smoothing)
        self.monotone = bool(monotone)
        self.hysteresis = int(hysteresis)
        check_hmm(hmm_advance, hmm_floor)
        self.hmm_advance = None if hmm_advance is None else float(hmm_advance)
        self.hmm_floor = float(hmm_floor)
        self._transition: np.ndarray | None = None
        if self.hmm_advance is not None:
            s, a = self.num_stages, self.hmm_advance
            t = np.eye(s) * (1.0 - a) + np.eye(s, k=1) * a
            t[-1, -1] = 1.0
            self._transition = t

    def init_state(self, batch: int) -> RewardState:
        state = {
            "filter_probs": np.zeros((batch, self.smoothing, self.num_stages)),
            "filter_raw": np.zeros((batch, self.hysteresis), dtype=np.int64),
            "filter_count": np.zeros(batch, dtype=np.int64),
            "filter_stage": np.zeros(batch, dtype=np.int64),
        }
        if self._transition is not None:
            state["filter_belief"] = np.zeros((batch, self.num_stages))
        return state

    def step(self, probs: np.ndarray, state: RewardState) -> tuple[np.ndarray, np.ndarray, RewardState]:
        """One frame per episode: ``probs`` (B, S) -> (stage (B,), smoothed probabilities (B, S), new state)."""
        probs = np.asarray(probs, dtype=np.float64)
        window = np.concatenate([state["filter_probs"][:, 1:], probs[:, None]], axis=1)
        count = state["filter_count"] + 1
        # slots not yet filled in an episode are zeros, so the sum is over the frames it has seen
        smooth = window.sum(axis=1) / np.minimum(count, self.smoothing)[:, None]
        belief = None
        if self._transition is not None:
            if "filter_belief" not in state:
                raise KeyError("this stage filter has hmm_advance set and needs a state from its own init_state (no 'filter_belief' in it)")
            start = np.zeros(self.num_stages)
            start[0] = 1.0
            # the reset frame is stage 0's; every later frame first takes one step of the chain
            before = np.where((count == 1)[:, None], start[None, :], state["filter_belief"] @ self._transition)
            belief = before * ((1.0 - self.hmm_floor) * smooth + self.hmm_floor / self.num_stages)
            belief /= belief.sum(axis=1, keepdims=True)
            smooth = belief
        pred = smooth.argmax(axis=1)
        raw = np.concatenate([state["filter_raw"][:, 1:], pred[:, None]], axis=1)
        if self.monotone:
            later = raw.min(axis=1)
            move = (count >= self.hysteresis) & (later > state["filter_stage"])
            stage = np.where(move, later, state["filter_stage"])
        else:
            stage = pred
        new = {"filter_probs": window, "filter_raw": raw, "filter_count": count, "filter_stage": stage.astype(np.int64)}
        if belief is not None:
            new["filter_belief"] = belief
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


def check_hmm(hmm_advance: float | None, hmm_floor: float) -> None:
    """Refuse stage-order filter settings outside their ranges, saying which and why."""
    if hmm_advance is not None and not (isinstance(hmm_advance, (int, float)) and 0.0 < float(hmm_advance) < 1.0):
        raise ValueError(f"hmm_advance={hmm_advance!r} must be None (no stage-order filter) or a probability in (0, 1): the chance per frame of moving on to the next stage")
    if not (isinstance(hmm_floor, (int, float)) and 0.0 < float(hmm_floor) <= 1.0):
        raise ValueError(f"hmm_floor={hmm_floor!r} must be in (0, 1]: the share of uniform evidence mixed into each frame's stage probabilities (0 would let one frame rule a stage out for good)")
