"""Stage-end queries from recorded episodes: what BODA is trained on and judged on.

A *query* is one moment BODA would be asked at: episode, stage ``s``, the stage's start frame, the frame
it is asked at, and the truth (the simulator's ``stages_done[end, s]``, recorded with the episode). The
same function makes them for training (a training set's episodes) and for evaluation (held-out ones):

* expert episodes: every stage at its true end (``expert``), and half-way through it (``premature``);
* mistake episodes: the stages before the failed one as for experts; the failed stage ``m`` (the first
  one never done) and the later ones at the time the stage would have ended, which is not recorded for
  a stage that failed, so it is estimated from the experts' median stage lengths (at 0.9, 1.0 and 1.2
  of it: the planner may ask a little early or late). ``case`` is ``mistake:<mode>``;
* random episodes: stage 0 at multiples of its median length (``random``).

Training labels per module follow the mistake's role (:data:`~stagegym.wrappers.boda.config.MISTAKE_ROLES`):
a right-action mistake is a match for the action module and a mismatch for the environment-change
module; an outcome-the-wrong-way mistake the other way round; everything premature or random is a
mismatch for both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from stagegym.data import Dataset

#: where in a failed stage's expected span a mistake episode is queried (fractions of the median length)
MISTAKE_FRACTIONS = (0.9, 1.0, 1.2)


@dataclass
class Queries:
    """Parallel arrays, one row per query; ``start``/``end`` index :attr:`frames` (all episodes' pixels) and
    :attr:`grip` (the gripper's state terms of the same frames; zero-width unless asked for)."""

    frames: np.ndarray  # (N, H, W, 3) uint8
    start: np.ndarray  # (Q,) int
    end: np.ndarray  # (Q,) int
    stage: np.ndarray  # (Q,) int
    truth: np.ndarray  # (Q,) bool, the simulator's stages_done[end, stage]
    action_label: np.ndarray  # (Q,) bool
    change_label: np.ndarray  # (Q,) bool
    case: np.ndarray  # (Q,) str
    episode: np.ndarray  # (Q,) int, position of the episode in the dataset
    grip: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))  # (N, G) float32, aligned with frames

    def __len__(self) -> int:
        return int(len(self.stage))

    def select(self, mask: np.ndarray) -> Queries:
        keys = ("start", "end", "stage", "truth", "action_label", "change_label", "case", "episode")
        return Queries(self.frames, *(getattr(self, k)[mask] for k in keys), grip=self.grip)


def stage_starts(ends: np.ndarray) -> np.ndarray:
    """Start frame of each stage: the previous stage's end (0 for the first)."""
    return np.r_[0, ends[:-1]].astype(np.int64)


def median_stage_lengths(dataset: Dataset) -> np.ndarray:
    """Median frames per stage over the successful expert episodes (>= 1)."""
    lengths = [np.diff(np.r_[0, ep.stage_ends]) for ep in dataset.episodes if ep.kind == "expert" and ep.success]
    if not lengths:
        raise ValueError(f"BODA needs successful expert demonstrations to learn stage lengths from; the dataset has none ({dataset.summary()}).")
    return np.maximum(np.median(np.stack(lengths), axis=0), 1.0)


def state_terms(dataset: Dataset, terms: Sequence[int]) -> np.ndarray:
    """The state terms ``terms`` of every frame of ``dataset`` ``(N, len(terms))`` float32 (zero-width for none):
    the gripper's for the change module (``grip``), the arm's own for the stage classifiers (``proprio``)."""
    terms = [int(t) for t in terms]
    if not terms:
        return np.zeros((sum(ep.num_frames for ep in dataset.episodes), 0), np.float32)
    if any(getattr(ep, "state", None) is None for ep in dataset.episodes):
        raise ValueError("this BODA model reads state terms beside the frames (grip or proprio): load the dataset with its states (load(path)).")
    from stagegym.data import check_state_layout

    check_state_layout(dataset)
    return np.concatenate([np.asarray(ep.state)[:, terms] for ep in dataset.episodes]).astype(np.float32)


def build_queries(dataset: Dataset, lengths: np.ndarray, roles: dict[str, str] | None = None, *, training: bool = False,
                  grip_terms: Sequence[int] = ()) -> Queries:  # fmt: skip
    """Every query of ``dataset`` (see the module docstring); ``roles`` maps mistake modes to their role.

    ``training`` adds, for each expert stage, the two frames after its end (still the end's action and
    outcome) and premature frames at a quarter and three quarters of the stage, so the thresholds are
    learned from more than one frame per stage end. ``grip_terms``: the state terms kept beside the frames."""
    roles = roles or {}
    if any(ep.pixels is None for ep in dataset.episodes):
        raise ValueError("BODA reads camera frames: record the demonstrations with pixels (the default of `stagegym demos collect`).")
    offsets = np.r_[0, np.cumsum([ep.num_frames for ep in dataset.episodes])].astype(np.int64)
    rows: list[tuple[int, int, int, bool, bool, bool, str, int]] = []
    n_stages = dataset.meta.num_stages
    for e, ep in enumerate(dataset.episodes):
        last = ep.num_frames - 1
        done = ep.stages_done
        base = offsets[e]

        def add(start: int, end: int, s: int, a: bool, c: bool, case: str) -> None:
            start, end = int(min(max(start, 0), last)), int(min(max(end, 0), last))
            rows.append((base + start, base + end, s, bool(done[end, s]), a, c, case, e))

        ends = ep.stage_ends
        starts = stage_starts(np.where(ends >= 0, ends, 0))
        reached = int(np.sum(ends >= 0)) if (ends >= 0).all() else int(np.argmax(ends < 0))
        kind = ep.kind
        for s in range(reached):  # stages this episode completed, in order: the expert's case
            add(starts[s], ends[s], s, True, True, "expert")
            add(starts[s], (starts[s] + ends[s]) // 2, s, False, False, "premature")
            if training:
                nxt = ends[s + 1] if s + 1 < len(ends) and ends[s + 1] >= 0 else last + 1
                for after in (1, 2):
                    if ends[s] + after < nxt:
                        add(starts[s], ends[s] + after, s, True, True, "expert")
                for f in (0.25, 0.75):
                    mid = int(starts[s] + f * (ends[s] - starts[s]))
                    if mid < ends[s]:
                        add(starts[s], mid, s, False, False, "premature")
        if kind == "random":
            for k in (1, 2, 3):
                add(0, int(round(k * lengths[0])), 0, False, False, "random")
        elif kind.startswith("mistake:") and reached < n_stages:
            role = roles.get(kind.split(":", 1)[1], "none")
            start = int(starts[reached]) if reached < len(starts) else 0
            for s in range(reached, n_stages):
                fractions = MISTAKE_FRACTIONS if s == reached else (1.0,)
                for f in fractions:
                    end = start + int(round(f * lengths[s]))
                    if s == reached:
                        add(start, end, s, role == "action", role == "outcome", kind)
                    elif role == "action":  # the motions go on without the object: later stages too
                        add(start, end, s, True, False, kind)
                start += int(round(lengths[s]))
                if start >= last:
                    break
    if not rows:
        raise ValueError(f"no stage-end queries in the dataset ({dataset.summary()}).")
    cols = list(zip(*rows))
    frames = np.concatenate([ep.pixels for ep in dataset.episodes]).astype(np.uint8)
    return Queries(
        frames=frames,
        start=np.asarray(cols[0], np.int64), end=np.asarray(cols[1], np.int64), stage=np.asarray(cols[2], np.int64),
        truth=np.asarray(cols[3], bool), action_label=np.asarray(cols[4], bool), change_label=np.asarray(cols[5], bool),
        case=np.asarray(cols[6]), episode=np.asarray(cols[7], np.int64), grip=state_terms(dataset, grip_terms),
    )  # fmt: skip


@dataclass
class Instructions:
    """Instruction images per demonstration and span: ``start[m, s]`` / ``end[m, s]`` are the images at
    the start and end of stage ``s`` (the start of stage 0 is the demonstration's first frame); ``start_grip`` /
    ``end_grip`` the gripper's state terms at those frames (zero-width unless asked for)."""

    start: np.ndarray  # (M, S, H, W, 3) uint8
    end: np.ndarray  # (M, S, H, W, 3) uint8
    start_grip: np.ndarray  # (M, S, G) float32
    end_grip: np.ndarray  # (M, S, G) float32


def instructions(dataset: Dataset, spans: int, jitter: float, seed: int, grip_terms: Sequence[int] = ()) -> Instructions:
    """The stage-end instruction images of the expert demonstrations at ``spans`` time spans
    (:func:`stagegym.data.instruction_images`), each paired with its stage's start image."""
    from stagegym.data import instruction_images

    inst = instruction_images(dataset, spans=spans, jitter=jitter, seed=seed)
    by_id = {ep.id: ep for ep in dataset.episodes}
    first = np.stack([by_id[int(i)].pixels[0] for i in inst.episode])
    start = np.concatenate([first[:, None], inst.images[:, :-1]], axis=1)
    terms = [int(t) for t in grip_terms]
    m, s = inst.times.shape
    end_grip = np.zeros((m, s, len(terms)), np.float32)
    start_grip = np.zeros((m, s, len(terms)), np.float32)
    if terms:
        for j, (e, times) in enumerate(zip(inst.episode, inst.times, strict=True)):
            state = np.asarray(by_id[int(e)].state)
            end_grip[j] = state[np.asarray(times, np.int64)][:, terms]
            start_grip[j] = np.concatenate([state[:1, terms], end_grip[j, :-1]])
    return Instructions(start=start.astype(np.uint8), end=inst.images.astype(np.uint8), start_grip=start_grip, end_grip=end_grip)


def progress_targets(ep) -> np.ndarray:
    """``(T, S)`` targets of the stage classifiers for one episode: for each stage the progress through
    it, 0 at its start, rising linearly to 1 at its end and 1 after (a stage never completed: 0 throughout,
    so random and failed motions teach the classifier what does not lead there)."""
    ends = ep.stage_ends
    t = np.arange(ep.num_frames, dtype=np.float64)[:, None]
    starts = stage_starts(np.where(ends >= 0, ends, 0))
    ramp = np.clip((t - starts) / np.maximum(ends - starts, 1), 0.0, 1.0)
    return np.where(ends >= 0, ramp, 0.0).astype(np.float32)
