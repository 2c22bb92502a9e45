"""Turn a results file into tables and plots: ``stagegym report RESULTS.jsonl [--out DIR]``.

Written to ``DIR`` (default: the results file's folder):

* ``report.md``: the main table in the layout of BODA's Table I (methods x tasks, success rate per
  stage, ``S. R.`` = the mean of the stage rates as in the paper, and ``H. I.``: whether the method
  needs human intervention, "no" for every automated method here), then the aggregates across seeds
  and tasks (IQM with 95% stratified-bootstrap CIs), reward quality and speed, and every run;
* ``table1.png``: a rendering of the main table; ``stage_success.png``: per-stage success bars with
  95% bootstrap CIs across seeds, one panel per task; ``aggregate.png``: IQM of success and of S.R.
  per method with CIs; ``learning_curves.png``: evaluation success vs env steps for the runs that
  logged a ``curve``;
* ``summary.json``: the numbers behind the tables.

A *method* is an agent trained with a reward plugin ("ppo + dense"); when one file holds variants of
the same pair (other budgets, episodes or kwargs), the varying fields are added to the label so
variants are never pooled.
"""

from __future__ import annotations

import json
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stagegym.bench.metrics import Interval, interval_estimate, stratified_bootstrap
from stagegym.bench.store import jsonable, read_records

HUMAN_INTERVENTION = "no"  # every method the bench runs rewards itself; none asks a person


# ---------------------------------------------------------------------- loading and grouping
def load_results(path: str | Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Finished and failed records of a results file. A run recorded more than once (merged files)
    counts once, its latest 'ok' record; a failed run that later succeeded is not listed as failed."""
    records = read_records(path)
    ok: OrderedDict[str, dict[str, Any]] = OrderedDict()
    errors: OrderedDict[str, dict[str, Any]] = OrderedDict()
    dupes = 0
    for rec in records:
        key = rec.get("key")
        if key is None:
            continue
        if rec.get("status") == "ok":
            dupes += key in ok
            ok[key] = rec
            errors.pop(key, None)
        elif key not in ok:
            errors[key] = rec
    if dupes:
        warnings.warn(f"{path}: {dupes} runs were recorded more than once; the latest record of each is used.", stacklevel=2)
    return list(ok.values()), list(errors.values())


def _short_env(env_id: str) -> str:
    return env_id.split("/")[-1].removesuffix("-v0")


def _variant(rec: dict[str, Any]) -> dict[str, Any]:
    run = rec["run"]
    return {**run["budget"], "episodes": run["episodes"], **{f"kw.{k}": v for k, v in run.get("agent_kwargs", {}).items()},
            **{f"env.{k}": v for k, v in run.get("env_kwargs", {}).items()}}


def method_labels(records: list[dict[str, Any]]) -> dict[str, str]:
    """Record key -> method label; variants of one agent+reward pair get their differing fields."""
    by_pair: OrderedDict[tuple[str, str], list[dict[str, Any]]] = OrderedDict()
    for rec in records:
        by_pair.setdefault((rec["run"]["agent"], rec["run"]["reward"]), []).append(rec)
    labels: dict[str, str] = {}
    for (agent, reward), recs in by_pair.items():
        base = f"{agent} + {reward}"
        variants = [_variant(r) for r in recs]
        keys = sorted({k for v in variants for k in v})
        varying = [k for k in keys if len({json.dumps(v.get(k), sort_keys=True) for v in variants}) > 1]
        for rec, var in zip(recs, variants):
            labels[rec["key"]] = base + (" (" + ", ".join(f"{k}={var.get(k)}" for k in varying) + ")" if varying else "")
    return labels


@dataclass
class Cell:
    """One method on one task: the per-run scores (one entry per seed)."""

    method: str
    env: str
    stages: list[str]
    seeds: list[int] = field(default_factory=list)
    stage_success: list[list[float]] = field(default_factory=list)  # runs x stages
    success: list[float] = field(default_factory=list)
    stage_mean: list[float] = field(default_factory=list)
    mean_return: list[float] = field(default_factory=list)
    reward_spearman: list[float] = field(default_factory=list)
    return_spearman: list[float] = field(default_factory=list)
    steps_per_s: list[float] = field(default_factory=list)
    train_s: list[float] = field(default_factory=list)
    curves: list[list[dict[str, Any]]] = field(default_factory=list)

    def stage_rates(self) -> np.ndarray:
        """Mean over seeds of each stage's success rate (each seed evaluated the same episode count)."""
        return np.asarray(self.stage_success, dtype=float).mean(axis=0)


def _grid_order(records: list[dict[str, Any]]):
    """Sort key putting records in the order of the grids that made them (agents, then rewards,
    envs, seeds as listed in the configs), not in the order parallel workers happened to finish."""
    order: dict[str, list[Any]] = {"agent": [], "reward": [], "env": [], "seeds": []}
    for rec in records:
        cfg = rec.get("config") or {}
        for key, seen in order.items():
            for v in cfg.get(key) or []:
                if v not in seen:
                    seen.append(v)
    for rec in records:  # names missing from configs (hand-made records) go last, in file order
        run = rec["run"]
        for key, v in (("agent", run["agent"]), ("reward", run["reward"]), ("env", run["env"]), ("seeds", run["seed"])):
            if v not in order[key]:
                order[key].append(v)

    def key(rec: dict[str, Any]) -> tuple[int, ...]:
        run = rec["run"]
        return (order["agent"].index(run["agent"]), order["reward"].index(run["reward"]),
                order["env"].index(run["env"]), order["seeds"].index(run["seed"]))

    return key


def build_cells(records: list[dict[str, Any]]) -> tuple[list[str], list[str], dict[tuple[str, str], Cell]]:
    """Group records into (method, env) cells; methods and envs keep their order of first appearance."""
    labels = method_labels(records)
    methods: list[str] = []
    envs: list[str] = []
    cells: dict[tuple[str, str], Cell] = {}
    for rec in sorted(records, key=_grid_order(records)):
        method, env = labels[rec["key"]], rec["run"]["env"]
        if method not in methods:
            methods.append(method)
        if env not in envs:
            envs.append(env)
        m = rec["metrics"]
        cell = cells.setdefault((method, env), Cell(method, env, list(rec.get("stages") or [f"stage {i}" for i in range(len(m["stage_success"]))])))
        cell.seeds.append(int(rec["run"]["seed"]))
        cell.stage_success.append([float(x) for x in m["stage_success"]])
        cell.success.append(float(m["success"]))
        cell.stage_mean.append(float(m["stage_mean"]))
        cell.mean_return.append(float(m["mean_return"]))
        cell.reward_spearman.append(np.nan if m.get("reward_spearman") is None else float(m["reward_spearman"]))
        cell.return_spearman.append(np.nan if m.get("return_spearman") is None else float(m["return_spearman"]))
        cell.steps_per_s.append(np.nan if m.get("eval_steps_per_s") is None else float(m["eval_steps_per_s"]))
        cell.train_s.append(float(rec.get("timing", {}).get("train_s", np.nan)))
        if rec.get("curve"):
            cell.curves.append(rec["curve"])
    return methods, envs, cells


# ---------------------------------------------------------------------- aggregates
@dataclass
class MethodSummary:
    method: str
    tasks: int
    runs: int
    success: Interval
    stage_mean: Interval
    mean_return: float
    reward_spearman: float
    return_spearman: float
    steps_per_s: float
    train_s: float
    note: str = ""


def _nanmean(x: list[float]) -> float:
    a = np.asarray(x, dtype=float)
    return float(np.nanmean(a)) if np.isfinite(a).any() else float("nan")


def summarize_methods(methods: list[str], envs: list[str], cells: dict[tuple[str, str], Cell], *, reps: int = 2000, seed: int = 0) -> list[MethodSummary]:
    """IQM + 95% stratified-bootstrap CI across seeds and tasks, per method (rliable when the seeds
    line up across tasks, numpy otherwise; see :mod:`stagegym.bench.metrics`)."""
    out = []
    for method in methods:
        mine = [cells[(method, e)] for e in envs if (method, e) in cells]
        estimates = []
        for attr in ("success", "stage_mean"):
            per_task = [np.asarray(getattr(c, attr)) for c in mine]
            estimates.append(interval_estimate(per_task, "iqm", reps=reps, seed=seed))
        pooled = lambda attr: _nanmean([x for c in mine for x in getattr(c, attr)])  # noqa: E731
        note = "" if len({len(c.seeds) for c in mine}) == 1 else "seeds differ by task: numpy bootstrap"
        out.append(
            MethodSummary(
                method=method,
                tasks=len(mine),
                runs=sum(len(c.seeds) for c in mine),
                success=estimates[0],
                stage_mean=estimates[1],
                mean_return=pooled("mean_return"),
                reward_spearman=pooled("reward_spearman"),
                return_spearman=pooled("return_spearman"),
                steps_per_s=pooled("steps_per_s"),
                train_s=pooled("train_s"),
                note=note,
            )
        )
    return out


# ---------------------------------------------------------------------- tables
def _pct(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f}%"


def _num(x: float, fmt: str = ".2f") -> str:
    return "n/a" if x is None or not np.isfinite(x) else format(x, fmt)


def table1_rows(methods: list[str], envs: list[str], cells: dict[tuple[str, str], Cell]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the BODA Table I layout: Meth. | Task | St. 1..St. K | S. R. | H. I.
    (the method name is printed on its first row only, as in the paper)."""
    k_max = max((len(c.stages) for c in cells.values()), default=0)
    header = ["Meth.", "Task", *[f"St. {i + 1}" for i in range(k_max)], "S. R.", "H. I."]
    rows = []
    for method in methods:
        first = True
        for env in envs:
            cell = cells.get((method, env))
            if cell is None:
                continue
            rates = cell.stage_rates()
            stage_cols = [_pct(rates[i]) if i < len(rates) else "-" for i in range(k_max)]
            rows.append([method if first else "", _short_env(env), *stage_cols, _pct(float(rates.mean())), HUMAN_INTERVENTION])
            first = False
    return header, rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    def esc(s: str) -> str:
        return str(s).replace("|", "\\|")

    lines = ["| " + " | ".join(esc(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def aggregate_rows(summaries: list[MethodSummary]) -> tuple[list[str], list[list[str]]]:
    header = ["Method", "Tasks", "Runs", "Success IQM [95% CI]", "S. R. IQM [95% CI]", "Return", "rho reward", "rho return", "Eval steps/s", "Train s"]
    rows = [
        [s.method, str(s.tasks), str(s.runs), s.success.fmt(), s.stage_mean.fmt(), _num(s.mean_return, ".3f"),
         _num(s.reward_spearman), _num(s.return_spearman), _num(s.steps_per_s, ".0f"), _num(s.train_s, ".1f")]
        for s in summaries
    ]
    return header, rows


def run_rows(records: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    header = ["Env", "Reward", "Agent", "Seed", "Success", "Stages", "Return", "rho reward", "rho return", "Eval steps/s", "Wall s"]
    rows = []
    for rec in records:
        run, m = rec["run"], rec["metrics"]
        rows.append([
            _short_env(run["env"]), run["reward"], run["agent"], str(run["seed"]), _pct(m["success"]),
            " / ".join(f"{100 * x:.0f}" for x in m["stage_success"]), _num(m["mean_return"], ".3f"),
            _num(m.get("reward_spearman") if m.get("reward_spearman") is not None else float("nan")),
            _num(m.get("return_spearman") if m.get("return_spearman") is not None else float("nan")),
            _num(m.get("eval_steps_per_s") or float("nan"), ".0f"), _num(rec.get("timing", {}).get("total_s", float("nan")), ".1f"),
        ])
    return header, rows


# ---------------------------------------------------------------------- plots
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
        ax.set_title(_short_env(env), fontsize=10)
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
        ax.set_title(_short_env(env), fontsize=10)
        ax.grid(alpha=0.3)
    legend_w += 0.6
    fig.set_figwidth(fig.get_figwidth() + 0.6)
    _legend_right(fig, legend_w)
    fig.savefig(path)
    return path


# ---------------------------------------------------------------------- the report
@dataclass
class Report:
    """What :func:`write_report` wrote, and the main table for printing."""

    markdown: Path
    images: list[Path]
    summary: Path
    table1: str
    header: list[str]
    rows: list[list[str]]
    n_ok: int
    n_failed: int


def write_report(results: str | Path, out_dir: str | Path | None = None, *, reps: int = 2000, seed: int = 0) -> Report:
    """Write ``report.md``, the PNGs and ``summary.json`` for a results file (see the module docstring)."""
    results = Path(results)
    if not results.exists():
        raise FileNotFoundError(f"no results file at {results}; run `stagegym bench --out {results}` first.")
    out = Path(out_dir) if out_dir is not None else results.parent
    out.mkdir(parents=True, exist_ok=True)
    ok, failed = load_results(results)
    methods, envs, cells = build_cells(ok)
    header, rows = table1_rows(methods, envs, cells)
    table1 = markdown_table(header, rows)
    summaries = summarize_methods(methods, envs, cells, reps=reps, seed=seed)
    agg_header, agg_rows = aggregate_rows(summaries)
    run_header, run_body = run_rows(sorted(ok, key=_grid_order(ok)))

    images: list[Path] = []
    plots_note = ""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        plots_note = "No plots: matplotlib is not installed (pip install matplotlib)."
        warnings.warn(plots_note, stacklevel=2)
    if ok and not plots_note:
        images.append(plot_table(header, rows, out / "table1.png", "Performance and comparison (layout of BODA Table I)"))
        images.append(plot_stage_success(methods, envs, cells, out / "stage_success.png", reps=reps, seed=seed))
        images.append(plot_aggregate(summaries, out / "aggregate.png"))
        curves = plot_learning_curves(methods, envs, cells, out / "learning_curves.png")
        if curves is not None:
            images.append(curves)

    versions = sorted({f"{r['version'].get('stagegym')}@{(r['version'].get('git_commit') or 'nogit')[:10]}"
                       + ("-dirty" if r["version"].get("git_dirty") else "") for r in ok + failed if r.get("version")})
    estimator = sorted({s.success.method for s in summaries})
    episodes = sorted({r["run"]["episodes"] for r in ok})
    md = [
        f"# stagegym benchmark report: {results.name}",
        "",
        f"{len(ok)} finished runs, {len(failed)} failed; {len(methods)} methods on {len(envs)} tasks; "
        f"{'/'.join(map(str, episodes)) or '-'} evaluation episodes per run. Code: {', '.join(versions) or 'unknown'}.",
        "",
        "## Performance and comparison (layout of BODA Table I)",
        "",
        table1,
        "",
        "St. k: fraction of evaluation episodes that completed stage k, pooled over seeds (stages complete in "
        "order, so the rates cannot rise from stage to stage). S. R.: the mean of the stage rates, BODA's definition. "
        "H. I.: human intervention needed; no method here asks a person (the `sparse`/`dense` rewards come from "
        "the simulator's ground truth, an oracle a real robot would lack).",
        "",
        "## Aggregates across seeds and tasks",
        "",
        markdown_table(agg_header, agg_rows),
        "",
        f"IQM: interquartile mean over all runs of all tasks; CI: 95% percentile interval of a stratified bootstrap "
        f"({reps} resamples, runs resampled within each task; {', '.join(estimator) or '-'}). Success: all stages done. "
        "rho reward: Spearman correlation of the per-step reward with the true stage progress (info['potential']) over "
        "the evaluation steps; rho return: the same for the reward accumulated so far in the episode (n/a: the reward "
        "was constant).",
        "",
    ]
    if images:
        md += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in images] + [""]
    elif plots_note:
        md += [plots_note, ""]
    md += ["## Runs", "", markdown_table(run_header, run_body), ""]
    if failed:
        md += ["## Failed runs (retried by `stagegym bench --resume`)", ""]
        md += [f"- {_short_env(r['run']['env'])} {r['run']['reward']} {r['run']['agent']} seed {r['run']['seed']}: `{r.get('error')}`" for r in failed]
        md.append("")
    md_path = out / "report.md"
    md_path.write_text("\n".join(md))

    summary_path = out / "summary.json"
    summary = {
        "results": str(results),
        "methods": [
            {**{k: v for k, v in s.__dict__.items() if not isinstance(v, Interval)},
             "success": s.success.__dict__, "stage_mean": s.stage_mean.__dict__}
            for s in summaries
        ],
        "cells": [
            {"method": c.method, "env": c.env, "stages": c.stages, "seeds": c.seeds, "stage_rates": c.stage_rates().tolist(),
             "success": float(np.mean(c.success))}
            for c in cells.values()
        ],
        "failed": [r["key"] for r in failed],
    }
    summary_path.write_text(json.dumps(jsonable(summary), indent=1))
    return Report(md_path, images, summary_path, table1, header, rows, len(ok), len(failed))
