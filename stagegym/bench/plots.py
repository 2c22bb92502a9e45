"""The report's PNGs: the main table, per-stage success with bootstrap CIs, the IQM aggregates and the
learning curves. Figures are drawn on matplotlib's Agg canvas without pyplot, so writing a report never
changes a caller's backend or leaks open figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from stagegym.bench.methods import Cell, MethodSummary, short_env
from stagegym.bench.metrics import Interval, stratified_bootstrap


def _figure(w: float, h: float):
    """A figure on the Agg canvas without pyplot, so the report never changes a caller's backend."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def plot_table(header: list[str], rows: list[list[str]], path: Path, title: str) -> Path:
    fig = _figure(max(6.0, 1.0 * len(header)), 0.6 + 0.32 * (len(rows) + 1))
    ax = fig.add_subplot(111)
    ax.axis("off")
    table = ax.table(cellText=rows or [["" for _ in header]], colLabels=header, loc="center", cellLoc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    table.scale(1.0, 1.25)
    table.auto_set_column_width(list(range(len(header))))
    for (r, _), c in table.get_celld().items():
        if r == 0:
            c.set_text_props(weight="bold")
            c.set_facecolor("#e8e8e8")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_stage_success(methods: list[str], envs: list[str], cells: dict[tuple[str, str], Cell], path: Path, *, reps: int, seed: int) -> Path:
    """Per-stage success (mean over seeds, as in the table) with 95% bootstrap CIs across seeds."""
    n = len(envs)
    legend_w = 0.6 + 0.065 * max((len(m) for m in methods), default=0)
    fig = _figure(max(5.0, 4.2 * n) + legend_w, 3.8)
    colors = _colors(len(methods))
    for j, env in enumerate(envs):
        ax = fig.add_subplot(1, n, j + 1)
        present = [m for m in methods if (m, env) in cells]
        stages = cells[(present[0], env)].stages if present else []
        width = 0.8 / max(1, len(present))
        x = np.arange(len(stages))
        for i, method in enumerate(present):
            cell = cells[(method, env)]
            runs = np.asarray(cell.stage_success, dtype=float)
            means, lo, hi = runs.mean(axis=0), [], []
            for k in range(runs.shape[1]):
                ivl = stratified_bootstrap(runs[:, k], "mean", reps=reps, seed=seed)
                lo.append(means[k] - ivl.low)
                hi.append(ivl.high - means[k])
            ax.bar(x + (i - (len(present) - 1) / 2) * width, 100 * means, width, yerr=100 * np.array([lo, hi]).clip(min=0),
                   capsize=2, color=colors[methods.index(method)], label=method)
        ax.set_xticks(x, stages, rotation=20, fontsize=8)
        ax.set_ylim(0, 105)
        ax.set_ylabel("success (%)")
        ax.set_title(short_env(env), fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Per-stage success (mean over seeds, 95% bootstrap CI)", fontsize=10)
    _legend_right(fig, legend_w, top=0.93)
    fig.savefig(path)
    return path


def _legend_right(fig, legend_w: float, top: float = 1.0) -> None:
    """One legend for all panels, right of them (inside a panel it hides bars; below, long labels clip)."""
    seen: dict[str, Any] = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), fontsize=7, loc="center right", frameon=False)
    fig.tight_layout(rect=(0, 0, 1 - legend_w / fig.get_figwidth(), top))


def plot_aggregate(summaries: list[MethodSummary], path: Path) -> Path:
    fig = _figure(9.0, 0.9 + 0.4 * max(1, len(summaries)))
    colors = _colors(len(summaries))
    for j, (attr, title) in enumerate((("success", "Success (IQM)"), ("stage_mean", "S. R.: mean stage success (IQM)"))):
        ax = fig.add_subplot(1, 2, j + 1)
        for i, s in enumerate(summaries):
            ivl: Interval = getattr(s, attr)
            ax.barh(i, 100 * (ivl.high - ivl.low), left=100 * ivl.low, height=0.6, color=colors[i], alpha=0.6)
            ax.plot([100 * ivl.point] * 2, [i - 0.3, i + 0.3], color="k", lw=1.5)
        ax.set_yticks(range(len(summaries)), [s.method for s in summaries] if j == 0 else [""] * len(summaries), fontsize=8)
        ax.set_xlim(-2, 102)
        ax.invert_yaxis()
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("%  (bar: 95% stratified bootstrap CI, line: IQM)", fontsize=8)
        ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_learning_curves(methods: list[str], envs: list[str], cells: dict[tuple[str, str], Cell], path: Path) -> Path | None:
    """Eval success vs env steps from runs that logged a ``curve`` (list of {env_steps, success});
    mean over seeds at each logged step. None when no run logged one."""
    with_curves = [(m, e) for (m, e), c in cells.items() if c.curves]
    if not with_curves:
        return None
    plot_envs = [e for e in envs if any(ce == e for _, ce in with_curves)]
    legend_w = 0.6 + 0.065 * max((len(m) for m in methods), default=0)
    fig = _figure(max(5.0, 4.2 * len(plot_envs)) + legend_w, 3.6)
    colors = _colors(len(methods))
    for j, env in enumerate(plot_envs):
        ax = fig.add_subplot(1, len(plot_envs), j + 1)
        for method in methods:
            cell = cells.get((method, env))
            if cell is None or not cell.curves:
                continue
            points: dict[int, list[float]] = {}
            stage_points: dict[int, list[float]] = {}
            for curve in cell.curves:
                for p in curve:
                    if "env_steps" in p and "success" in p:
                        points.setdefault(int(p["env_steps"]), []).append(float(p["success"]))
                    if "env_steps" in p and p.get("stage_success"):
                        stage_points.setdefault(int(p["env_steps"]), []).append(float(np.mean(p["stage_success"])))
            color = colors[methods.index(method)]
            steps = sorted(points)
            ax.plot(steps, [100 * np.mean(points[s]) for s in steps], marker="o", ms=3, color=color, label=f"{method}: success")
            if stage_points:
                st = sorted(stage_points)
                ax.plot(st, [100 * np.mean(stage_points[s]) for s in st], ls="--", color=color, alpha=0.7, label=f"{method}: S. R.")
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation during training (%)")
        ax.set_ylim(-2, 102)
        ax.set_title(short_env(env), fontsize=10)
        ax.grid(alpha=0.3)
    legend_w += 0.6
    fig.set_figwidth(fig.get_figwidth() + 0.6)
    fig.suptitle("Evaluation during training (mean over seeds; success: all stages, S. R.: mean stage success)", fontsize=10)
    _legend_right(fig, legend_w, top=0.9)
    fig.savefig(path)
    return path


__all__ = ["plot_aggregate", "plot_learning_curves", "plot_stage_success", "plot_table"]
