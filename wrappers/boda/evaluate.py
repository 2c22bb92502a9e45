"""Judgement quality of BODA on held-out episodes: is "stage complete" what the simulator says?

Every stage-end query of the held-out set (:func:`~stagegym.wrappers.boda.samples.build_queries`) is
judged by ``boda``, ``boda-A`` and ``boda-B``; the truth is the simulator's ``stages_done`` at the queried
frame. Reported per stage and overall: accuracy, precision, recall and F1 of "complete". A *hard case*
(a mistake mode: Tetris ``slip``, Push ``short``, ``knock``, ...) is the mistake's queries together with the
expert queries of the same stages, so its F1 says whether BODA tells the mistake from the real thing.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from stagegym.wrappers.boda.config import VARIANTS
from stagegym.wrappers.boda.model import BODAReward
from stagegym.wrappers.boda.samples import Queries


@dataclass
class Scores:
    """Counts and rates of one group of queries (precision/recall NaN where undefined)."""

    n: int
    positives: int
    accuracy: float
    precision: float
    recall: float
    f1: float

    @classmethod
    def of(cls, truth: np.ndarray, pred: np.ndarray) -> Scores:
        truth, pred = np.asarray(truth, bool), np.asarray(pred, bool)
        tp, fp, fn = (float(np.sum(a & b)) for a, b in ((truth, pred), (~truth, pred), (truth, ~pred)))
        precision = tp / (tp + fp) if tp + fp else float("nan")
        recall = tp / (tp + fn) if tp + fn else float("nan")
        f1 = 2 * tp / (2 * tp + fp + fn) if 2 * tp + fp + fn else float("nan")
        return cls(int(len(truth)), int(truth.sum()), float(np.mean(truth == pred)) if len(truth) else float("nan"), precision, recall, f1)


def judge_all(model: BODAReward, q: Queries) -> dict[str, np.ndarray]:
    """Each variant's verdict on every query."""
    start, end = q.frames[q.start], q.frames[q.end]
    grips = (q.grip[q.start], q.grip[q.end]) if q.grip.shape[1] else (None, None)
    return {variant: model.judge(start, end, q.stage, *grips, modules=modules) for variant, modules in VARIANTS.items()}


def judgement_rows(model: BODAReward, q: Queries, *, task: str, demos: int) -> list[dict]:
    """One row per (variant, group): ``overall``, ``stage k``, and each hard case."""
    verdicts = judge_all(model, q)
    groups: list[tuple[str, np.ndarray]] = [("overall", np.ones(len(q), bool))]
    groups += [(f"stage {s} ({model.stage_names[s]})", q.stage == s) for s in range(model.num_stages)]
    for case in sorted(c for c in set(q.case.tolist()) if c.startswith("mistake:")):
        mine = q.case == case
        stages = np.unique(q.stage[mine])
        groups.append((f"hard: {case.split(':', 1)[1]}", mine | ((q.case == "expert") & np.isin(q.stage, stages))))
    rows = []
    for variant, pred in verdicts.items():
        for name, mask in groups:
            rows.append({"task": task, "demos": demos, "variant": variant, "group": name, **asdict(Scores.of(q.truth[mask], pred[mask]))})
    return rows


def markdown_table(rows: list[dict], goal: float = 0.95) -> str:
    """The rows as a markdown table; F1 below ``goal`` is marked."""

    def pct(x: float) -> str:
        return "—" if not np.isfinite(x) else f"{100 * x:.1f}"

    out = ["| task | demos | variant | group | n (pos) | acc % | prec % | rec % | F1 % |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f1 = pct(r["f1"]) + (" ✗" if np.isfinite(r["f1"]) and r["f1"] < goal else "")
        out.append(f"| {r['task']} | {r['demos']} | {r['variant']} | {r['group']} | {r['n']} ({r['positives']}) | {pct(r['accuracy'])} | {pct(r['precision'])} | {pct(r['recall'])} | {f1} |")
    return "\n".join(out)


def plot_f1(rows: list[dict], path, demos: int) -> None:
    """Bar chart of F1 per task and group (overall and hard cases), one bar per variant, at ``demos`` demos."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if r["demos"] == demos and (r["group"] == "overall" or r["group"].startswith("hard"))]
    labels = sorted({(r["task"], r["group"]) for r in sel}, key=lambda x: (x[0], x[1] != "overall", x[1]))
    variants = list(VARIANTS)
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(labels)), 3.6))
    width = 0.8 / len(variants)
    for j, v in enumerate(variants):
        vals = [next((r["f1"] for r in sel if (r["task"], r["group"]) == lab and r["variant"] == v), np.nan) for lab in labels]
        ax.bar(np.arange(len(labels)) + j * width, np.nan_to_num(vals), width, label=v)
    ax.axhline(0.95, color="k", lw=0.8, ls="--", label="goal 0.95")
    ax.set_xticks(np.arange(len(labels)) + 0.4 - width / 2, [f"{t}\n{g}" for t, g in labels], fontsize=7)
    ax.set_ylabel("F1 of 'stage complete'")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"BODA judgement on held-out seeds ({demos} demos)")
    ax.legend(fontsize=7, ncol=4, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
