"""Figures of what a reward says along an episode: its reward and its stage estimate against the true stage.

One drawing routine (:func:`draw_episode_curves`) serves the held-out grid of ``stagegym rewards eval``
(:func:`plot_episode_grid`: one column per episode kind, expert, each mistake mode, random) and the
bench's rollout videos (:mod:`stagegym.bench.rollout_video`, the same two panels under the frames), so a
reader sees the same picture in both places. Figures are drawn on matplotlib's Agg canvas without pyplot:
no backend is changed and no figure is left open.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: colours of the three curves, the same in every figure and video
REWARD_COLOUR = "#1f77b4"
PREDICTED_COLOUR = "#d62728"
TRUE_COLOUR = "#2ca02c"


@dataclass
class EpisodeCurves:
    """Per-frame traces of one scored episode (the reset frame first).

    ``reward[t]`` is the reward for arriving at frame ``t`` (``reward[0]``, the reset frame's, is not part
    of the return); ``predicted`` the reward's stage estimate (None when it gives none); ``true_stage``
    the ground-truth stages done (0..num_stages).
    """

    kind: str
    seed: int
    reward: np.ndarray
    predicted: np.ndarray | None
    true_stage: np.ndarray

    @property
    def episode_return(self) -> float:
        return float(np.sum(self.reward[1:]))


def figure(width: float, height: float, dpi: int = 110) -> Any:
    """A matplotlib figure on the Agg canvas, without pyplot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def draw_episode_curves(
    ax_reward: Any,
    ax_stage: Any,
    reward: np.ndarray,
    predicted: np.ndarray | None,
    true_stage: np.ndarray,
    stage_names: Sequence[str],
    *,
    reward_label: str = "learned reward",
    fontsize: float = 7,
    legend: bool = True,
) -> None:
    """Reward per step on ``ax_reward``; predicted stage (solid) and true stage (dashed) on ``ax_stage``.

    Both stage curves are "the stage being worked on" (0..n-1, the last stage once all are done, which is
    what a stage estimate predicts); the frame where every stage is done is marked with a dotted line.
    """
    n = len(stage_names)
    t = np.arange(len(reward))
    ax_reward.plot(t, reward, color=REWARD_COLOUR, lw=1.0, label=reward_label)
    ax_reward.set_ylabel("reward / step", fontsize=fontsize)
    ax_reward.tick_params(labelsize=fontsize - 1)
    ax_reward.grid(alpha=0.3)
    truth = np.minimum(np.asarray(true_stage), n - 1)
    ax_stage.step(t, truth, where="post", color=TRUE_COLOUR, lw=1.8, ls="--", label="true stage")
    if predicted is not None:
        ax_stage.step(t, np.clip(predicted, 0, n - 1), where="post", color=PREDICTED_COLOUR, lw=1.0, label="predicted stage")
    done = np.flatnonzero(np.asarray(true_stage) >= n)
    if done.size:
        for ax in (ax_reward, ax_stage):
            ax.axvline(done[0], color="k", ls=":", lw=0.8, label="all stages done" if ax is ax_stage else None)
    ax_stage.set_yticks(range(n), [f"{k} {name}" for k, name in enumerate(stage_names)], fontsize=fontsize - 1)
    ax_stage.set_ylim(-0.3, n - 0.7)
    ax_stage.set_xlabel("step (control steps)", fontsize=fontsize)
    ax_stage.tick_params(labelsize=fontsize - 1)
    ax_stage.grid(alpha=0.3)
    for ax in (ax_reward, ax_stage):
        ax.set_xlim(0, max(len(reward) - 1, 1))
    if legend:
        ax_reward.legend(fontsize=fontsize - 1, loc="upper left", frameon=False)
        ax_stage.legend(fontsize=fontsize - 1, loc="lower right", frameon=False)


def kind_examples(episodes: Sequence[Any], outputs: Sequence[Any]) -> list[EpisodeCurves]:
    """The first episode of each kind (in order of first appearance) with the model's outputs on it."""
    seen: dict[str, EpisodeCurves] = {}
    for ep, out in zip(episodes, outputs):
        if ep.kind not in seen:
            seen[ep.kind] = EpisodeCurves(ep.kind, int(ep.seed), np.asarray(out.reward, dtype=np.float64),
                                          None if out.stage is None else np.asarray(out.stage), np.asarray(ep.stage))  # fmt: skip
    return list(seen.values())


def plot_episode_grid(curves: Sequence[EpisodeCurves], stage_names: Sequence[str], path: str | Path, *, title: str) -> Path:
    """One PNG: a column per episode kind (expert, each mistake mode, random), the reward on top and the
    predicted vs true stage below, so where a reward pays a failure or misreads a stage shows at a glance."""
    if not curves:
        raise ValueError("no episodes to plot; the held-out data is empty.")
    cols = len(curves)
    fig = figure(max(3.2 * cols, 6.0), 4.6)
    grid = fig.add_gridspec(2, cols, height_ratios=(1.0, 1.0), hspace=0.08)
    for j, c in enumerate(curves):
        ax_r = fig.add_subplot(grid[0, j])
        ax_s = fig.add_subplot(grid[1, j], sharex=ax_r)
        draw_episode_curves(ax_r, ax_s, c.reward, c.predicted, c.true_stage, stage_names, legend=j == 0)
        ax_r.tick_params(labelbottom=False)
        ax_r.set_title(f"{c.kind} (seed {c.seed})\nreturn {c.episode_return:.2f}", fontsize=8)
        if j:
            ax_r.set_ylabel("")
            ax_s.set_ylabel("")
            ax_s.tick_params(labelleft=False)
    fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=0.16 if cols < 3 else 0.09, right=0.98, top=0.84, bottom=0.11, wspace=0.12)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


__all__ = ["EpisodeCurves", "draw_episode_curves", "figure", "kind_examples", "plot_episode_grid"]
