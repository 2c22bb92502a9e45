"""Instruction images: the frame at the end of each stage of each demonstration (BODA, Sec. III-A).

BODA extracts one image per stage end from a video demonstration and, to enrich a small set,
"extracted the introduction images from the video several times using different time spans". Here
the stage ends are exact (the env's ground-truth stage events), and ``spans > 1`` adds sets whose
frame times are jittered within each stage's own span, so the extra sets show the same stage ends a
little earlier or later without ever crossing into a neighbouring stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stagegym.data.dataset import Dataset, DatasetError


@dataclass
class InstructionSet:
    """``images[m, k]`` is set ``m``'s image of the end of stage ``k``, taken at observation
    ``times[m, k]`` of episode ``episode[m]``; ``span[m]`` is 0 for the exact stage ends and
    ``1..spans-1`` for the jittered extractions."""

    images: np.ndarray  # (M, S, H, W, 3) uint8
    times: np.ndarray  # (M, S) int
    episode: np.ndarray  # (M,) int
    span: np.ndarray  # (M,) int
    stage_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(len(self.images))


def instruction_images(
    dataset: Dataset,
    *,
    spans: int = 1,
    jitter: float = 0.25,
    seed: int = 0,
    kinds: tuple[str, ...] = ("expert",),
) -> InstructionSet:
    """Extract the stage-end frames of every successful episode of ``kinds``.

    Args:
        spans: extractions per episode; the first is exact, the others jittered.
        jitter: largest shift of a jittered frame, as a fraction of the stage's length (the steps
            between the previous stage end and this one); shifts stay inside
            ``(previous end, next end)`` so the order of the stage ends is kept.
        seed: seed of the jitter.
    """
    if spans < 1:
        raise ValueError(f"spans must be >= 1, got {spans}")
    if not 0.0 <= jitter < 1.0:
        raise ValueError(f"jitter must be in [0, 1), got {jitter}")
    rng = np.random.default_rng(seed)
    images, times, eps, span_ids = [], [], [], []
    for ep in dataset.episodes:
        if ep.kind not in kinds or not ep.success:
            continue
        ends = ep.stage_ends
        if (ends < 0).any():  # cannot happen for a successful episode; guard against hand-made files
            continue
        starts = np.r_[0, ends[:-1]]
        nexts = np.r_[ends[1:], ep.num_frames]
        for m in range(spans):
            if m == 0:
                t = ends.copy()
            else:
                length = np.maximum(ends - starts, 1)
                shift = np.rint(rng.uniform(-jitter, jitter, size=len(ends)) * length).astype(np.int64)
                # stay after the previous stage's end and before the next one's (the last stays in the episode)
                t = np.clip(ends + shift, starts + 1, np.maximum(nexts - 1, starts + 1))
                t = np.minimum(t, ep.num_frames - 1)
            images.append(ep.pixels[t])
            times.append(t)
            eps.append(ep.id)
            span_ids.append(m)
    if not images:
        raise DatasetError(
            f"no successful episodes of kind {kinds} in the dataset ({dataset.summary()}); "
            "collect expert demonstrations with `stagegym demos collect ENV --episodes N`."
        )
    return InstructionSet(
        images=np.stack(images).astype(np.uint8),
        times=np.stack(times).astype(np.int64),
        episode=np.asarray(eps, dtype=np.int64),
        span=np.asarray(span_ids, dtype=np.int64),
        stage_names=dataset.meta.stage_names,
    )
