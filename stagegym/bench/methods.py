"""Results records grouped for the report: which record belongs to which *method*, and the per-task
cells and per-method aggregates the tables and plots are drawn from.

A *method* is an agent trained with a reward plugin ("ppo + dense"). When one file holds variants of the
same pair (other budgets, episodes, agent, env or reward kwargs, e.g. two reward models given by
``reward_kwargs.model_path``), the varying fields are added to the label, so variants are never pooled.
"""

from __future__ import annotations

import json
import warnings
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stagegym.bench.metrics import Interval, interval_estimate
from stagegym.bench.store import read_records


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


def short_env(env_id: str) -> str:
    """``stagegym/PushBall-v0`` -> ``PushBall``, for table cells."""
    return env_id.split("/")[-1].removesuffix("-v0")


def _variant(rec: dict[str, Any]) -> dict[str, Any]:
    """Every field of a run's identity, other than env, agent, reward and seed, that can tell two
    methods apart; flattened so the label can name just the fields that vary."""
    run = rec["run"]
    budget = dict(run["budget"])
    extras = budget.pop("extras", {})
    return {
        **budget,
        **{f"extras.{k}": v for k, v in extras.items()},
        "episodes": run["episodes"],
        **{f"kw.{k}": v for k, v in run.get("agent_kwargs", {}).items()},
        **{f"env.{k}": v for k, v in run.get("env_kwargs", {}).items()},
        **{f"reward.{k}": v for k, v in run.get("reward_kwargs", {}).items()},
    }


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
    steps_per_s: list[float] = field(default_factory=list)
    train_s: list[float] = field(default_factory=list)
    curves: list[list[dict[str, Any]]] = field(default_factory=list)

    def stage_rates(self) -> np.ndarray:
        """Mean over seeds of each stage's success rate (each seed evaluated the same episode count)."""
        return np.asarray(self.stage_success, dtype=float).mean(axis=0)


def grid_order(records: list[dict[str, Any]]) -> Callable[[dict[str, Any]], tuple[int, ...]]:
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
    for rec in sorted(records, key=grid_order(records)):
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
        cell.mean_return.append(np.nan if m["mean_return"] is None else float(m["mean_return"]))  # None: a NaN return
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
                steps_per_s=pooled("steps_per_s"),
                train_s=pooled("train_s"),
                note=note,
            )
        )
    return out


__all__ = ["Cell", "MethodSummary", "build_cells", "grid_order", "load_results", "method_labels", "short_env", "summarize_methods"]
