"""Run a benchmark grid: plan it, dispatch its runs to processes or Ray, and append one record per
finished run to the results file.

The parent process is the only writer of the results file; workers return records (from
:func:`stagegym.bench.execute.execute_run`). So a run is recorded exactly when it has finished, a kill
of the bench at any moment loses only runs in flight, and ``--resume`` (the default) continues from
the file. :func:`run_bench` holds the file's lock (:class:`~stagegym.bench.store.ResultsLock`) from the
moment it reads which runs are done until its last record, so a second bench on the same file refuses
to start instead of running the same runs again; :func:`plan_bench` only reads.

A grid names code: ``module:Class`` agents are imported. Grids do that only when the caller says so
(``allow_import=True``, the CLI's ``--allow-import``); agents registered as entry points are installed
code and need no flag.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stagegym.bench.config import DEFAULT_AGENTS, BenchConfig, RunSpec, expand, resolve_env, resolve_reward
from stagegym.bench.execute import error_record, execute_run, run_env_kwargs
from stagegym.bench.learned import fittable
from stagegym.bench.progress import BenchProgress
from stagegym.bench.store import (
    ResultsLock,
    ResultsWriteError,
    append_record,
    check_results_path,
    done_keys,
    move_aside,
    read_records,
)

#: testing hook: the bench SIGKILLs itself after appending this many records (a real, uncatchable kill)
CRASH_ENV_VAR = "STAGEGYM_BENCH_CRASH_AFTER"

OnRecord = Callable[[dict[str, Any]], None]


# ---------------------------------------------------------------------- planning
@dataclass
class Plan:
    """The grid after name resolution: all runs, the ones still to do (as the results file said when
    planned; :func:`run_bench` reads it again under its lock), and agents left out."""

    config: BenchConfig
    runs: list[RunSpec]
    todo: list[RunSpec]
    skipped_agents: dict[str, str] = field(default_factory=dict)
    existing: list[dict[str, Any]] = field(default_factory=list)


def plan_bench(cfg: BenchConfig, *, allow_import: bool = False, models: dict[tuple[str, str], Path] | None = None) -> Plan:
    """Resolve envs, rewards and agents (clear errors listing the known names), check each reward's env
    kwargs against the grid's, expand the grid and drop runs already recorded. Reads, never writes.

    Agents that do not import are skipped with a note when the agent list is the built-in default (the
    quick grid runs with whatever exists); an explicitly requested agent that does not import is a
    :class:`~stagegym.plugins.PluginError`. A ``module:Class`` agent is imported only with
    ``allow_import=True`` (a PluginError says so otherwise). ``models`` are the fitted files of the
    grid's learned rewards (:func:`stagegym.bench.learned.prepare`); without them, runs of a learned
    reward that has no ``model_path`` are planned but not checked (a dry run before fitting)."""
    from stagegym.bench.agents import agent_available, load_agent_class
    from stagegym.plugins import PluginError, available

    cfg = dataclasses.replace(cfg, env=[resolve_env(e) for e in cfg.env], reward=[resolve_reward(r) for r in cfg.reward])
    imports = [a for a in cfg.agent if ":" in a and a not in available("agents")]
    if imports and not allow_import:
        raise PluginError(
            f"the grid names agents by module path ({', '.join(imports)}): running it imports that code. A grid file is code "
            "then; if you trust it, pass --allow-import (allow_import=True), or register the agent as a 'stagegym.agents' entry point."
        )
    check_results_path(cfg.out_path)
    skipped: dict[str, str] = {}
    costs: dict[str, int] = {}
    default_agents = list(cfg.agent) == list(DEFAULT_AGENTS)
    for name in cfg.agent:
        ok, why = agent_available(name)
        if ok:
            costs[name] = int(load_agent_class(name).cost)
        elif default_agents:
            skipped[name] = why
        else:
            raise PluginError(f"{why} Or drop {name!r} from --agent.")
    if not costs:
        raise PluginError(f"no agent of {cfg.agent} imports: " + "; ".join(skipped.values()))
    runs = expand(cfg, agents=list(costs), models=models)
    runs.sort(key=lambda s: -costs[s.agent])  # stable: long runs first, so workers end together
    _check_env_kwargs([s for s in runs if not (fittable(s.reward) and "model_path" not in s.reward_kwargs)])

    existing = _existing_records(cfg, repair=False)
    done = done_keys(existing)
    todo = [s for s in runs if s.key not in done]
    return Plan(cfg, runs, todo, skipped, existing)


def _existing_records(cfg: BenchConfig, *, repair: bool) -> list[dict[str, Any]]:
    """The records a grid resumes from (none with --overwrite); FileExistsError if it may not resume."""
    if cfg.overwrite:
        return []
    out = cfg.out_path
    existing = read_records(out, repair=repair)
    if existing and not cfg.resume:
        raise FileExistsError(
            f"{out} already has {len(existing)} records; pass --resume to skip the runs it has, "
            "--overwrite to move it aside and start again, or --out for another file."
        )
    return existing


def _check_env_kwargs(runs: list[RunSpec]) -> None:
    """Merge every distinct (env_kwargs, reward, reward_kwargs) once, so a conflict between the grid and
    a reward is a ValueError before any run starts rather than one failed record per seed."""
    seen: set[str] = set()
    for spec in runs:
        key = json.dumps([spec.env_kwargs, spec.reward, spec.reward_kwargs], sort_keys=True, default=str)
        if key not in seen:
            seen.add(key)
            run_env_kwargs(spec.env_kwargs, spec.reward, spec.reward_kwargs)


# ---------------------------------------------------------------------- execution
@dataclass
class BenchResult:
    """What a bench invocation did."""

    out: Path
    planned: int
    already_done: int
    new_records: list[dict[str, Any]]
    seconds: float
    skipped_agents: dict[str, str]
    interrupted: bool = False
    moved_to: Path | None = None

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.new_records if r.get("status") != "ok"]


def run_bench(
    cfg: BenchConfig,
    *,
    plan: Plan | None = None,
    console: Any = None,
    show_progress: bool = True,
    allow_import: bool = False,
) -> BenchResult:
    """Run the grid's missing runs and append their records to ``cfg.out_path``, holding the file's
    lock throughout (:class:`~stagegym.bench.store.BenchBusyError` if another bench holds it).

    Which runs are missing is read again once the lock is held, so a plan made earlier cannot repeat
    runs another bench finished since. A record that cannot be written (a full disk) stops the bench
    with a :class:`~stagegym.bench.store.ResultsWriteError`; the records before it are intact."""
    plan = plan or plan_bench(cfg, allow_import=allow_import)
    with ResultsLock(plan.config.out_path):
        moved = move_aside(plan.config.out_path) if plan.config.overwrite else None
        done = done_keys(_existing_records(plan.config, repair=True))
        plan = dataclasses.replace(plan, todo=with_videos([s for s in plan.runs if s.key not in done], plan.runs, plan.config))
        result = _run_locked(plan, console, show_progress)
    result.moved_to = moved
    return result


def with_videos(todo: list[RunSpec], runs: list[RunSpec], cfg: BenchConfig) -> list[RunSpec]:
    """``todo`` with a video folder set on the run of each method and task whose seed is the lowest of the
    grid's (one rollout video per method and task, :mod:`stagegym.bench.rollout_video`); unchanged with
    ``videos`` off. The folder is ``videos/`` beside the results file."""
    if not cfg.videos:
        return todo

    def group(spec: RunSpec) -> str:
        key = spec.key_dict()
        del key["seed"]
        return json.dumps(key, sort_keys=True, default=str)

    lowest: dict[str, int] = {}
    for spec in runs:
        lowest[group(spec)] = min(lowest.get(group(spec), spec.seed), spec.seed)
    folder = str(cfg.out_path.parent / "videos")
    return [dataclasses.replace(s, video_dir=folder) if s.seed == lowest[group(s)] else s for s in todo]


def _run_locked(plan: Plan, console: Any, show_progress: bool) -> BenchResult:
    from rich.console import Console

    console = console or Console()
    cfg = plan.config  # names resolved
    out = cfg.out_path
    config_dict = cfg.to_dict()
    log_root = str(cfg.log_root) if cfg.log_root else None
    crash_after = int(os.environ.get(CRASH_ENV_VAR, "0") or 0)
    new: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def on_record(rec: dict[str, Any]) -> None:
        try:
            append_record(out, rec)
        except OSError as exc:
            raise ResultsWriteError(
                f"could not append the record of run {rec.get('run_id')} to {out}: {exc.strerror or exc}. The {len(new)} runs "
                "this bench recorded before it, and all earlier records, are intact (at worst the last line is cut short). "
                "Free the space (or fix the mount) and run the same command again: resume repairs the file and runs what is missing."
            ) from exc
        new.append(rec)
        if crash_after and len(new) >= crash_after:
            os.kill(os.getpid(), signal.SIGKILL)

    interrupted = False
    with BenchProgress(console, len(plan.runs), len(plan.runs) - len(plan.todo), enabled=show_progress) as progress:
        try:
            if not plan.todo:
                pass
            elif cfg.backend == "ray":
                _run_ray(cfg, plan.todo, log_root, config_dict, on_record, progress)
            elif cfg.workers == 0:
                for spec in plan.todo:
                    progress.running([spec])
                    rec = execute_run(spec, log_root=log_root, config=config_dict, backend="inline")
                    on_record(rec)
                    progress.finished(spec, rec)
            else:
                _run_pool(cfg, plan.todo, log_root, config_dict, on_record, progress)
        except KeyboardInterrupt:
            interrupted = True
            console.print(f"[yellow]interrupted: {len(new)} runs recorded in {out}; run the same command again to resume.[/]")
    return BenchResult(out, len(plan.runs), len(plan.runs) - len(plan.todo), new, time.perf_counter() - t0, plan.skipped_agents, interrupted)


def _worker_init(parent_pid: int) -> None:
    """Pool worker setup: one BLAS/torch thread per worker (the workers *are* the parallelism), and a
    watchdog that exits when the parent dies (a SIGKILLed bench must not leave orphans training)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _run_pool(
    cfg: BenchConfig, todo: list[RunSpec], log_root: str | None, config_dict: dict[str, Any], on_record: OnRecord, progress: BenchProgress
) -> None:
    ctx = mp.get_context("spawn")  # fork would copy MuJoCo/GL state and torch threads into children
    workers = min(cfg.workers, len(todo))
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),))
    try:
        futures: dict[Future, RunSpec] = {
            pool.submit(execute_run, spec, log_root=log_root, config=config_dict, backend="local"): spec for spec in todo
        }
        pending = set(futures)
        while pending:
            progress.running([futures[f] for f in pending if f.running()][:workers])
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in finished:
                spec = futures[fut]
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker killed by the OS
                    rec = error_record(spec, exc, config_dict, "local")
                on_record(rec)
                progress.finished(spec, rec)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_ray(
    cfg: BenchConfig, todo: list[RunSpec], log_root: str | None, config_dict: dict[str, Any], on_record: OnRecord, progress: BenchProgress
) -> None:
    """One Ray task per run. A local Ray gets ``workers`` CPUs; with ``address`` the cluster's nodes
    must have stagegym installed (same version: the records say which one ran)."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError("--backend ray needs Ray: pip install 'ray>=2.9' (or use the local backend).") from exc
    started = False
    if not ray.is_initialized():
        if cfg.address:
            ray.init(address=cfg.address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(1, cfg.workers), include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(execute_run)
        refs = {remote.remote(spec, log_root=log_root, config=config_dict, backend="ray"): spec for spec in todo}
        while refs:
            progress.in_flight(len(refs))
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            for ref in ready:
                spec = refs.pop(ref)
                try:
                    rec = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a dead worker / node
                    rec = error_record(spec, exc, config_dict, "ray")
                on_record(rec)
                progress.finished(spec, rec)
    finally:
        if started:
            ray.shutdown()


__all__ = ["CRASH_ENV_VAR", "BenchResult", "Plan", "plan_bench", "run_bench", "with_videos"]
