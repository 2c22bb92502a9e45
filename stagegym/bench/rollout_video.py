"""One evaluation rollout per method and task as a short video for the report: the presentation camera's
frames on top, and under them the reward the agent trained on, the reward's stage estimate and the true
stage as curves (drawn by :func:`stagegym.wrappers.quality_plots.draw_episode_curves`, as in
``stagegym rewards eval``), with a cursor at the current step. A reader sees where a reward goes wrong.

:class:`RolloutRecorder` is fed by :func:`stagegym.bench.execute.evaluate` during the run's first
evaluation episode (no extra rollout); :meth:`RolloutRecorder.write` makes ``<stem>.mp4`` (every frame) and
``<stem>.gif`` (every ``gif_every``-th frame, for the markdown). Frames are rendered with the
fast settings (no shadows: ~10x cheaper on a CPU) at a small size, so a video costs about a second of
rendering per 200 steps; the static curves are drawn once and only the cursor moves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

#: frame size of the videos (within the env's default offscreen buffer, 256 x 256)
WIDTH, HEIGHT = 256, 192
#: height of the curves under the frames
STRIP_HEIGHT = 176


class RolloutRecorder:
    """Collects the frames and per-step traces of one episode; see the module docstring."""

    def __init__(self, width: int = WIDTH, height: int = HEIGHT) -> None:
        self.width, self.height = int(width), int(height)
        self.frames: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.predicted: list[int | None] = []
        self.true_stage: list[int] = []
        self.stage_names: tuple[str, ...] = ()
        self.fps = 20
        self._renderer: Any = None

    def reset(self, env: Any, info: dict[str, Any]) -> None:
        """The episode's first frame (after ``env.reset``)."""
        from stagegym.sim.render import CameraRenderer

        base = env.unwrapped
        self.stage_names = tuple(base.task.stage_names)
        self.fps = int(base.metadata.get("render_fps", 20))
        if self._renderer is None:
            self._renderer = CameraRenderer(base.model, base.task.presentation_camera, self.width, self.height, fast=True)
        self._keep(base, 0.0, info)

    def step(self, env: Any, reward: float, info: dict[str, Any]) -> None:
        """One step's frame, the reward the agent got and the stages (true, and the reward's estimate if any)."""
        self._keep(env.unwrapped, float(reward), info)

    def _keep(self, base: Any, reward: float, info: dict[str, Any]) -> None:
        self.frames.append(self._renderer.rgb(base.data))
        self.rewards.append(reward)
        self.true_stage.append(int(info["stage"]))
        self.predicted.append(int(info["reward_stage"]) if "reward_stage" in info else None)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ output
    def write(self, folder: str | Path, stem: str, *, title: str, reward_label: str = "learned reward", gif_every: int = 4) -> dict[str, Any]:
        """Write ``<stem>.mp4`` and ``<stem>.gif`` under ``folder``; return their paths, the frame count and
        the traces drawn (``reward``, ``true_stage``, ``predicted_stage``: None without a stage estimate), which
        the run's record keeps so the curves can be checked or redrawn without the video."""
        import imageio.v2 as imageio

        if not self.frames:
            raise ValueError("no frames recorded: call reset() and step() during an episode first.")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        strip, cursor_x, rows = self._strip(title, reward_label)
        video = [self._compose(frame, strip, cursor_x[t], rows) for t, frame in enumerate(self.frames)]
        mp4, gif = folder / f"{stem}.mp4", folder / f"{stem}.gif"
        imageio.mimwrite(mp4, np.stack(video), fps=self.fps, macro_block_size=1)
        small = video[::gif_every]
        imageio.mimwrite(gif, small, duration=1000 * gif_every / self.fps, loop=0)
        predicted = None if any(p is None for p in self.predicted) else [int(p) for p in self.predicted]
        return {"mp4": str(mp4), "gif": str(gif), "frames": len(video), "reward": [round(r, 6) for r in self.rewards],
                "true_stage": list(self.true_stage), "predicted_stage": predicted}  # fmt: skip

    def _strip(self, title: str, reward_label: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        """The curves as an RGB image the width of a frame, the cursor's pixel column per step, and the
        pixel rows the cursor spans (the plot area)."""
        from stagegym.wrappers.quality_plots import draw_episode_curves, figure

        dpi = 100
        fig = figure(self.width / dpi, STRIP_HEIGHT / dpi, dpi=dpi)
        ax_r = fig.add_axes((0.25, 0.56, 0.72, 0.30))
        ax_s = fig.add_axes((0.25, 0.17, 0.72, 0.33), sharex=ax_r)
        predicted = None if any(p is None for p in self.predicted) else np.asarray(self.predicted)
        draw_episode_curves(ax_r, ax_s, np.asarray(self.rewards), predicted, np.asarray(self.true_stage), self.stage_names,
                            reward_label=reward_label, fontsize=5, legend=False)  # fmt: skip
        ax_r.tick_params(labelbottom=False)
        ax_r.set_ylabel("reward", fontsize=5)
        ax_s.set_xlabel("step", fontsize=5, labelpad=1)
        handles = [*ax_r.get_legend_handles_labels()[0], *ax_s.get_legend_handles_labels()[0]]
        labels = [*ax_r.get_legend_handles_labels()[1], *ax_s.get_legend_handles_labels()[1]]
        fig.legend(handles, labels, loc="upper center", ncol=4, fontsize=4.5, frameon=False, bbox_to_anchor=(0.5, 1.0), handlelength=1.5)
        fig.text(0.5, 0.005, title, ha="center", va="bottom", fontsize=4.5)
        fig.canvas.draw()
        image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        height = image.shape[0]
        steps = np.arange(len(self.rewards))
        xs = ax_s.transData.transform(np.c_[steps, np.zeros_like(steps)])[:, 0]
        top = height - int(ax_r.get_window_extent().y1)
        bottom = height - int(ax_s.get_window_extent().y0)
        return image, np.clip(np.round(xs).astype(int), 0, image.shape[1] - 1), (max(top, 0), min(bottom, height))

    def _compose(self, frame: np.ndarray, strip: np.ndarray, x: int, rows: tuple[int, int]) -> np.ndarray:
        panel = strip.copy()
        panel[rows[0] : rows[1], max(x - 1, 0) : x + 1] = (0, 0, 0)
        return np.concatenate([frame, panel], axis=0)


def video_stem(env: str, reward: str, agent: str) -> str:
    """File name of a method's video on a task: ``PushBall-dense-ppo``."""
    short = env.split("/")[-1].removesuffix("-v0")
    return f"{short}-{reward}-{agent}".replace(":", ".").replace("/", "_")


__all__ = ["HEIGHT", "STRIP_HEIGHT", "WIDTH", "RolloutRecorder", "video_stem"]
