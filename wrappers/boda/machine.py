"""BODA's stage machine (Sec. III-B) as a pure function of a batch of reward states.

Per episode the state holds the stages BODA has passed (``stage``), whether it is resetting (``mode``),
the image at the start of the current stage (``start``: the environment-change module compares the
stage's start and end) and the gripper's terms then (``start_grip``, zero-width for a model that does not
read them, :attr:`BODAConfig.grip`), the last potential and counts of BODA's verdicts. One step, per episode:

* ``advance`` on stage ``k``: the reward comes from ``C_k``. Once ``C_k >= alpha`` BODA judges
  ``(start, now, k)``: *pass* -> ``k + 1``, the current image starts the next stage; *fail* -> ``reset``.
* ``reset``: the target is ``C_{k-1}`` (the paper's reset: back to where stage ``k`` begins). It ends,
  and stage ``k`` starts again from the current image, once the frame looks like the start of stage
  ``k``: ``C_{k-1} >= alpha`` (nothing to check for ``k = 0``) and ``C_k < alpha``.

Potential ``Phi = (k + C_k) / S`` while advancing and ``k / S`` while resetting (1 when all stages are
passed), so a failed judgement costs what the stage looked worth and passing a stage keeps it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from stagegym.contracts import RewardState

ADVANCE, RESET = 0, 1
#: judgement codes of :func:`step` (``RewardOutput.extras["judge"]``)
NONE, PASS, FAIL = 0, 1, -1
VERDICTS = {NONE: "none", PASS: "pass", FAIL: "fail"}

#: ``judge(start_frames, end_frames, stages, start_grip, end_grip) -> bool array``, one row per episode asked
Judge = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def init_state(batch: int, height: int, width: int, grip: int = 0) -> RewardState:
    return {
        "stage": np.zeros(batch, np.int64),
        "mode": np.zeros(batch, np.int64),
        "start": np.zeros((batch, height, width, 3), np.uint8),
        "start_grip": np.zeros((batch, grip), np.float32),
        "fresh": np.ones(batch, bool),
        "phi": np.zeros(batch, np.float64),
        "passes": np.zeros(batch, np.int64),
        "fails": np.zeros(batch, np.int64),
    }


def check_state(state: RewardState, batch: int, height: int, width: int, grip: int = 0) -> None:
    """A ValueError naming what is wrong with a state that :func:`init_state` did not make."""
    want = init_state(1, height, width, grip)
    if set(state) != set(want):
        raise ValueError(f"a BODA reward state has keys {sorted(want)}; got {sorted(state)} (make one with model.init_state(batch)).")
    for key, ref in want.items():
        arr = np.asarray(state[key])
        if arr.shape != (batch, *ref.shape[1:]):
            raise ValueError(f"BODA reward state {key!r} has shape {arr.shape}, expected {(batch, *ref.shape[1:])} (one row per observation).")


def potential(stage: np.ndarray, mode: np.ndarray, probs: np.ndarray, stages: int) -> np.ndarray:
    k = np.minimum(stage, stages - 1)
    p = np.where((mode == ADVANCE) & (stage < stages), probs[np.arange(len(stage)), k], 0.0)
    return np.minimum((stage + p) / stages, 1.0)


def step(probs: np.ndarray, frames: np.ndarray, state: RewardState, judge: Judge, alpha: float,
         grips: np.ndarray | None = None) -> tuple[RewardState, np.ndarray, np.ndarray]:  # fmt: skip
    """One observation per episode: ``(new state, judgement codes, target stage)``; ``state`` is not modified.

    ``probs`` are ``C_s(frame)`` ``(B, S)``; ``grips`` the gripper's terms of each observation ``(B, G)``, for a
    state made with ``grip=G`` (None: zero-width).
    """
    b, stages = probs.shape
    rows = np.arange(b)
    new = {k: np.array(v, copy=True) for k, v in state.items()}
    grips = np.zeros((b, 0), np.float32) if grips is None else np.asarray(grips, np.float32)
    fresh = np.asarray(state["fresh"], bool).copy()
    new["start"][fresh] = frames[fresh]
    new["start_grip"][fresh] = grips[fresh]
    new["fresh"][:] = False
    stage, mode = new["stage"], new["mode"]
    verdict = np.zeros(b, np.int64)
    active = stage < stages
    k = np.minimum(stage, stages - 1)
    p_now = probs[rows, k]
    # resets that end on this frame
    prev_ok = np.where(k > 0, probs[rows, np.maximum(k - 1, 0)] >= alpha, True)
    back = active & (mode == RESET) & prev_ok & (p_now < alpha)
    mode[back] = ADVANCE
    new["start"][back] = frames[back]
    new["start_grip"][back] = grips[back]
    # judgements
    ask = np.flatnonzero(active & (mode == ADVANCE) & (p_now >= alpha) & ~fresh)
    if len(ask):
        ok = np.asarray(judge(new["start"][ask], frames[ask], k[ask], new["start_grip"][ask], grips[ask]), bool)
        passed, failed = ask[ok], ask[~ok]
        stage[passed] += 1
        new["start"][passed] = frames[passed]
        new["start_grip"][passed] = grips[passed]
        new["passes"][passed] += 1
        verdict[passed] = PASS
        mode[failed] = RESET
        new["fails"][failed] += 1
        verdict[failed] = FAIL
    target = np.where(mode == RESET, np.maximum(stage - 1, 0), np.minimum(stage, stages - 1))
    return new, verdict, target
