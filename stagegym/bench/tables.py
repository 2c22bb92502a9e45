"""The report's tables as header + rows of strings (the BODA Table I layout, the aggregates, every run),
and their markdown: one formatting for the markdown file, the PNG table and the terminal."""

from __future__ import annotations

from typing import Any

import numpy as np

from stagegym.bench.methods import Cell, MethodSummary, short_env

HUMAN_INTERVENTION = "no"  # every method the bench runs rewards itself; none asks a person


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
            rows.append([method if first else "", short_env(env), *stage_cols, _pct(float(rates.mean())), HUMAN_INTERVENTION])
            first = False
    return header, rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    def esc(s: str) -> str:
        return str(s).replace("|", "\\|")

    lines = ["| " + " | ".join(esc(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def aggregate_rows(summaries: list[MethodSummary]) -> tuple[list[str], list[list[str]]]:
    header = ["Method", "Tasks", "Runs", "Success IQM [95% CI]", "S. R. IQM [95% CI]", "Return", "Eval steps/s", "Train s"]
    rows = [
        [s.method, str(s.tasks), str(s.runs), s.success.fmt(), s.stage_mean.fmt(), _num(s.mean_return, ".3f"),
         _num(s.steps_per_s, ".0f"), _num(s.train_s, ".1f")]
        for s in summaries
    ]
    return header, rows


def run_rows(records: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    header = ["Env", "Reward", "Agent", "Seed", "Success", "Stages", "Return", "Eval steps/s", "Wall s"]
    rows = []
    for rec in records:
        run, m = rec["run"], rec["metrics"]
        rows.append([
            short_env(run["env"]), run["reward"], run["agent"], str(run["seed"]), _pct(m["success"]),
            " / ".join(f"{100 * x:.0f}" for x in m["stage_success"]), _num(m["mean_return"], ".3f"),
            _num(m.get("eval_steps_per_s") or float("nan"), ".0f"), _num(rec.get("timing", {}).get("total_s", float("nan")), ".1f"),
        ])
    return header, rows


__all__ = ["HUMAN_INTERVENTION", "aggregate_rows", "markdown_table", "run_rows", "table1_rows"]
