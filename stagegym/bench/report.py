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
* ``quality-<reward>-<Env>.png``: the learned rewards' held-out curves (reward and stage estimate vs true
  stage, one episode per kind), shown under the reward-quality table the report opens with;
* ``## Evaluation rollouts``: per method and task, the GIF of one evaluation episode with its reward and
  stage curves (and a link to the MP4), from the videos the bench wrote (``videos/``, see
  :mod:`stagegym.bench.rollout_video`);
* ``summary.json``: the numbers behind the tables.

Which records form a method is :mod:`stagegym.bench.methods`' job; the tables are built in
:mod:`stagegym.bench.tables` and drawn in :mod:`stagegym.bench.plots`; this module puts them together.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stagegym.bench.learned import quality_rows, read_quality
from stagegym.bench.methods import build_cells, grid_order, load_results, method_labels, short_env, summarize_methods
from stagegym.bench.metrics import Interval
from stagegym.bench.plots import plot_aggregate, plot_learning_curves, plot_stage_success, plot_table
from stagegym.bench.store import check_results_path, jsonable
from stagegym.bench.tables import aggregate_rows, markdown_table, run_rows, table1_rows


QUALITY_NOTE = (
    "Each learned reward was fitted on the bench's demonstrations and judged on held-out seeds (never the training ones) "
    "with `stagegym.wrappers.quality`: stage accuracy of its live stage estimate per frame; VOC, Spearman's rho of its "
    "potential with time on expert episodes; AUROC of the episode return, expert vs each failing kind (the worst kind "
    "shown); whether every expert episode out-earns every failing one; Kendall's tau of return vs true progress over a "
    "ladder of policies (experts with growing noise, mistakes, random), and (Kendall Φ) of the final predicted potential "
    "vs true progress over the same ladder: the estimate's own ranking, without the per-step cost (1 - gamma) Phi that a "
    "summed potential-form return charges an episode stopped in a late stage until its time limit; EPIC distance of its potential to the "
    "simulator's (0 = same up to shaping and scale). `stagegym rewards eval MODEL --data HELDOUT.h5` gives the details."
)


class NoRecordsError(ValueError):
    """A results file without one valid record: there is nothing to report."""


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
    quality_header: list[str] | None = None
    quality_rows: list[list[str]] | None = None


def write_report(results: str | Path, out_dir: str | Path | None = None, *, reps: int = 2000, seed: int = 0) -> Report:
    """Write ``report.md``, the PNGs and ``summary.json`` for a results file (see the module docstring)."""
    results = Path(results)
    if not results.exists():
        raise FileNotFoundError(f"no results file at {results}; run `stagegym bench --out {results}` first.")
    check_results_path(results)
    out = Path(out_dir) if out_dir is not None else results.parent
    if out.exists() and not out.is_dir():
        raise ValueError(f"the report goes to a folder, and {out} is not one; give --out a folder.")
    ok, failed = load_results(results)
    if not ok and not failed:
        raise NoRecordsError(f"{results} holds no valid record (see the warnings above); nothing to report.")
    out.mkdir(parents=True, exist_ok=True)
    methods, envs, cells = build_cells(ok)
    header, rows = table1_rows(methods, envs, cells)
    table1 = markdown_table(header, rows)
    summaries = summarize_methods(methods, envs, cells, reps=reps, seed=seed)
    agg_header, agg_rows = aggregate_rows(summaries)
    run_header, run_body = run_rows(sorted(ok, key=grid_order(ok)))
    prepared = read_quality(out / "reward_quality.json")
    q_header, q_rows = quality_rows(prepared) if prepared else (None, None)
    q_figures = _quality_figures(prepared, out)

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
        *(["## Learned rewards on held-out seeds", "", markdown_table(q_header, q_rows), "", QUALITY_NOTE, ""] if q_rows else []),
        *[line for p in q_figures for line in (f"![{p.stem}]({p.name})", "")],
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
        "Return: of the reward the agent trained on (its scale differs between rewards); success comes from the simulator.",
        "",
    ]
    if images:
        md += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in images] + [""]
    elif plots_note:
        md += [plots_note, ""]
    md += _rollout_section(ok, out)
    md += ["## Runs", "", markdown_table(run_header, run_body), ""]
    if failed:
        md += ["## Failed runs (retried by `stagegym bench --resume`)", ""]
        md += [f"- {short_env(r['run']['env'])} {r['run']['reward']} {r['run']['agent']} seed {r['run']['seed']}: `{r.get('error')}`" for r in failed]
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
    return Report(md_path, images, summary_path, table1, header, rows, len(ok), len(failed), q_header, q_rows)


def _quality_figures(prepared: dict, out: Path) -> list[Path]:
    """Copy each learned reward's held-out curves figure into the report folder (so the report is
    self-contained); the copies, in table order."""
    figures = []
    for (env, reward), p in prepared.items():
        if p.figure is not None and Path(p.figure).is_file():
            dest = out / f"quality-{reward}-{short_env(env)}.png"
            if Path(p.figure).resolve() != dest.resolve():
                shutil.copyfile(p.figure, dest)
            figures.append(dest)
    return figures


def _rollout_section(records: list[dict], out: Path) -> list[str]:
    """Markdown: one row per method and task with the GIF of its recorded evaluation episode and the MP4."""
    labels = method_labels(records)
    rows = []
    for rec in sorted(records, key=grid_order(records)):
        video = rec.get("rollout") or {}
        gif, mp4 = video.get("gif"), video.get("mp4")
        if not gif or not Path(gif).is_file():
            continue
        episode = next((e for e in rec.get("episodes", []) if e.get("seed") == video.get("episode_seed")), {})
        result = "success" if episode.get("success") else f"{sum(episode.get('stages_done', []))}/{len(rec.get('stages') or [])} stages"
        rel = lambda p: Path(os.path.relpath(p, out)).as_posix()  # noqa: E731
        rows.append(f"| {labels[rec['key']]} | {short_env(rec['run']['env'])} | {result} | ![{Path(gif).stem}]({rel(gif)}) | [MP4]({rel(mp4)}) |")
    if not rows:
        return []
    return [
        "## Evaluation rollouts",
        "",
        "One evaluation episode per method and task (the lowest seed's first): the camera, and under it the reward the agent "
        "trained on (blue), the reward's stage estimate (red, learned rewards only) and the true stage (green, dashed), with "
        "a cursor at the current step. Where red leaves green, the reward misreads the task.",
        "",
        "| Method | Task | Episode | Rollout | Video |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


__all__ = ["NoRecordsError", "Report", "write_report"]
