"""Run a benchmark grid: plan it, execute each run (train, then evaluate against ground truth) in
parallel processes or on Ray, and append one record per finished run to the results file.

The parent process is the only writer of the results file; workers return records. So a run is
recorded exactly when it has finished, a kill of the bench at any moment loses only runs in flight,
and ``--resume`` (the default) continues from the file. What a run measures:

* per-stage and overall success over ``episodes`` evaluation episodes, from the env's ground truth
  (``info["stages_done"]``, ``info["is_success"]``), each episode on its own unseen seed;
* mean return of the reward the agent trained with (the plugin's reward);
* reward quality: Spearman's rho between the per-step plugin reward and the true stage progress
  ``info["potential"]`` over all evaluation steps (``reward_spearman``), and between the episode's
  reward-to-date and the potential (``return_spearman``). The first suits rewards that estimate
  progress (most learned rewards); the second suits shaping and event rewards (``dense`` pays
  potential *differences*, so its reward-to-date is the potential itself, rho = 1);
* evaluation env steps/s, training and evaluation wall time, the agent's own ``stats`` and its
  learning ``curve`` if it keeps one (e.g. SB3Agent with ``eval_freq``).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import platform
import signal
import socket
import subprocess
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from stagegym.bench.config import DEFAULT_AGENTS, BenchConfig, RunSpec, expand, resolve_env, resolve_reward
from stagegym.bench.store import SCHEMA, append_record, done_keys, move_aside, read_records

#: testing hook: the bench SIGKILLs itself after appending this many records (a real, uncatchable kill)
CRASH_ENV_VAR = "STAGEGYM_BENCH_CRASH_AFTER"


# ---------------------------------------------------------------------- provenance
@lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """stagegym's version and, when it runs from a git checkout, the commit and whether it is dirty."""
    import mujoco

    import stagegym

    out: dict[str, Any] = {
        "stagegym": stagegym.__version__,
        "git_commit": None,
        "git_dirty": None,
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
    }
    where = Path(stagegym.__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
        if commit.returncode == 0:
            out["git_commit"] = commit.stdout.strip()
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"], cwd=where, capture_output=True, text=True, timeout=10
            )
            out["git_dirty"] = bool(dirty.stdout.strip()) if dirty.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def host_info(backend: str) -> dict[str, Any]:
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "pid": os.getpid(),
        "backend": backend,
    }


# ---------------------------------------------------------------------- one run
class RunEnvFactory:
    """Makes the run's env with its reward plugin applied. A class, not a lambda, so that agents can
    pickle it into subprocess vector envs; it imports stagegym itself for fresh interpreters."""

    def __init__(
        self, env_id: str, reward: str, env_kwargs: dict[str, Any] | None = None, reward_kwargs: dict[str, Any] | None = None
    ) -> None:
        self.env_id, self.reward, self.env_kwargs = env_id, reward, dict(env_kwargs or {})
        self.reward_kwargs = dict(reward_kwargs or {})

    def __call__(self):
        import gymnasium as gym

        import stagegym  # noqa: F401 - registers the ids
        from stagegym.wrappers import make_reward

        return make_reward(self.reward, gym.make(self.env_id, **self.env_kwargs), **self.reward_kwargs)


def evaluate(env: Any, act: Callable[[Any], Any], seeds: list[int]) -> dict[str, Any]:
    """Play one episode per seed; return the run's metrics and per-episode details."""
    from stagegym.bench.metrics import spearman

    n_stages = env.unwrapped.task.num_stages
    episodes: list[dict[str, Any]] = []
    all_r: list[np.ndarray] = []
    all_cum: list[np.ndarray] = []
    all_pot: list[np.ndarray] = []
    steps = 0
    t0 = time.perf_counter()
    for s in seeds:
        obs, info = env.reset(seed=int(s))
        rewards: list[float] = []
        potentials: list[float] = []
        while True:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            rewards.append(float(reward))
            potentials.append(float(info["potential"]))
            if terminated or truncated:
                break
        steps += len(rewards)
        r = np.asarray(rewards)
        all_r.append(r)
        all_cum.append(np.cumsum(r))
        all_pot.append(np.asarray(potentials))
        episodes.append(
            {
                "seed": int(s),
                "return": float(r.sum()),
                "length": len(rewards),
                "stages_done": [bool(x) for x in np.asarray(info["stages_done"])],
                "success": bool(info["is_success"]),
                "final_potential": float(info["potential"]),
                "sim_unstable": bool(info.get("sim_unstable", False)),
            }
        )
    seconds = time.perf_counter() - t0
    done = np.array([e["stages_done"] for e in episodes], dtype=bool).reshape(len(episodes), n_stages)
    stage_success = done.mean(axis=0)
    returns = np.array([e["return"] for e in episodes])
    r_cat, cum_cat, pot_cat = np.concatenate(all_r), np.concatenate(all_cum), np.concatenate(all_pot)
    metrics = {
        "success": float(np.mean([e["success"] for e in episodes])),
        "stage_success": stage_success.tolist(),
        # BODA's "S.R.": the mean of the per-stage success rates
        "stage_mean": float(stage_success.mean()),
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "mean_length": float(np.mean([e["length"] for e in episodes])),
        "reward_spearman": spearman(r_cat, pot_cat),
        "return_spearman": spearman(cum_cat, pot_cat),
        "eval_steps": int(steps),
        "eval_seconds": seconds,
        "eval_steps_per_s": steps / seconds if seconds > 0 else None,
        "unstable_episodes": int(sum(e["sim_unstable"] for e in episodes)),
    }
    return {"metrics": metrics, "episodes": episodes}


def execute_run(spec: RunSpec, *, log_root: str | None = None, config: dict[str, Any] | None = None, backend: str = "local") -> dict[str, Any]:
    """Train and evaluate one run; return its record (``status`` 'ok' or 'error', never raises for a
    failing agent, so one broken method does not stop the grid)."""
    from stagegym.contracts import Budget
    from stagegym.bench.agents import make_agent

    started = time.time()
    t0 = time.perf_counter()
    record: dict[str, Any] = {
        "schema": SCHEMA,
        "key": spec.key,
        "run_id": spec.run_id,
        "run": spec.key_dict(),
        "config": config or {},
        "version": code_version(),
        "host": host_info(backend),
    }
    train_s = eval_s = 0.0
    log_dir: Path | None = None
    try:
        import stagegym  # noqa: F401 - fresh worker interpreters need the ids registered

        make_env = RunEnvFactory(spec.env, spec.reward, spec.env_kwargs, spec.reward_kwargs)
        agent = make_agent(spec.agent, **spec.agent_kwargs)
        log_dir = Path(log_root) / spec.run_id if log_root else None
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
        budget = Budget(env_steps=spec.env_steps, planner_iterations=spec.planner_iterations, wall_time_s=spec.wall_time_s)
        t_train = time.perf_counter()
        agent.learn(make_env, budget=budget, seed=spec.seed, log_dir=log_dir)
        train_s = time.perf_counter() - t_train
        env = make_env()
        try:
            record["stages"] = [s.name for s in env.unwrapped.task.stages]
            t_eval = time.perf_counter()
            result = evaluate(env, agent.policy(env), spec.eval_seeds())
            eval_s = time.perf_counter() - t_eval
        finally:
            env.close()
        record.update(status="ok", metrics=result["metrics"], episodes=result["episodes"])
        record["agent_stats"] = dict(getattr(agent, "stats", {}) or {})
        curve = getattr(agent, "curve", None)
        if curve:
            record["curve"] = list(curve)
    except Exception as exc:  # noqa: BLE001 - recorded, and retried by --resume
        record.update(status="error", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    if log_dir is not None and log_dir.is_dir() and not any(log_dir.iterdir()):
        log_dir.rmdir()  # the agent logged nothing: leave no empty folder behind
    elif log_dir is not None:
        record["log_dir"] = str(log_dir)
    record["timing"] = {
        "train_s": train_s,
        "eval_s": eval_s,
        "total_s": time.perf_counter() - t0,
        "started": _iso(started),
        "finished": _iso(time.time()),
    }
    return record


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t))


def _error_record(spec: RunSpec, exc: BaseException, config: dict[str, Any], backend: str) -> dict[str, Any]:
    """A record for a run whose worker died (the run function itself never raises)."""
    return {
        "schema": SCHEMA,
        "key": spec.key,
        "run_id": spec.run_id,
        "run": spec.key_dict(),
        "config": config,
        "version": code_version(),
        "host": host_info(backend),
        "status": "error",
        "error": f"worker failed: {type(exc).__name__}: {exc}",
        "timing": {"finished": _iso(time.time())},
    }


# ---------------------------------------------------------------------- planning
@dataclass
class Plan:
    """The grid after name resolution: all runs, the ones still to do, and agents left out."""

    config: BenchConfig
    runs: list[RunSpec]
    todo: list[RunSpec]
    skipped_agents: dict[str, str] = field(default_factory=dict)
    existing: list[dict[str, Any]] = field(default_factory=list)
    moved_to: Path | None = None


def plan_bench(cfg: BenchConfig) -> Plan:
    """Resolve envs, rewards and agents (clear errors listing the known names), expand the grid and
    drop runs already recorded. Agents whose module does not import are skipped with a note when the
    agent list is the built-in default (the quick grid runs with whatever exists); an explicitly
    requested agent that does not import is an error."""
    from stagegym.bench.agents import AgentUnavailable, agent_available, agent_cost, agent_spec

    cfg = dataclasses.replace(cfg, env=[resolve_env(e) for e in cfg.env], reward=[resolve_reward(r) for r in cfg.reward])
    skipped: dict[str, str] = {}
    agents: list[str] = []
    default_agents = list(cfg.agent) == list(DEFAULT_AGENTS)
    for name in cfg.agent:
        agent_spec(name)  # unknown name -> ValueError listing the known ones
        ok, why = agent_available(name)
        if ok:
            agents.append(name)
        elif default_agents:
            skipped[name] = why
        else:
            raise AgentUnavailable(why)
    if not agents:
        raise AgentUnavailable(f"no agent of {cfg.agent} imports: " + "; ".join(skipped.values()))
    runs = expand(cfg, agents=agents)
    runs.sort(key=lambda s: -agent_cost(s.agent))  # stable: long runs first, so workers end together

    out = cfg.out_path
    moved = None
    if cfg.overwrite:
        moved = move_aside(out)
        existing: list[dict[str, Any]] = []
    else:
        existing = read_records(out, repair=True)
        if existing and not cfg.resume:
            raise FileExistsError(
                f"{out} already has {len(existing)} records; pass --resume to skip the runs it has, "
                "--overwrite to move it aside and start again, or --out for another file."
            )
    done = done_keys(existing)
    todo = [s for s in runs if s.key not in done]
    return Plan(cfg, runs, todo, skipped, existing, moved)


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

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.new_records if r.get("status") != "ok"]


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


def run_bench(
    cfg: BenchConfig,
    *,
    plan: Plan | None = None,
    console: Any = None,
    show_progress: bool = True,
) -> BenchResult:
    """Run the grid's missing runs and append their records to ``cfg.out_path``."""
    from rich.console import Console

    console = console or Console()
    plan = plan or plan_bench(cfg)
    cfg = plan.config  # names resolved
    out = cfg.out_path
    config_dict = cfg.to_dict()
    log_root = str(cfg.log_root) if cfg.log_root else None
    crash_after = int(os.environ.get(CRASH_ENV_VAR, "0") or 0)
    new: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def on_record(rec: dict[str, Any]) -> None:
        append_record(out, rec)
        new.append(rec)
        if crash_after and len(new) >= crash_after:
            os.kill(os.getpid(), signal.SIGKILL)

    with _Progress(console, len(plan.runs), len(plan.runs) - len(plan.todo), enabled=show_progress) as progress:
        interrupted = False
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


def _run_pool(cfg, todo, log_root, config_dict, on_record, progress) -> None:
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
                    rec = _error_record(spec, exc, config_dict, "local")
                on_record(rec)
                progress.finished(spec, rec)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_ray(cfg, todo, log_root, config_dict, on_record, progress) -> None:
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
                    rec = _error_record(spec, exc, config_dict, "ray")
                on_record(rec)
                progress.finished(spec, rec)
    finally:
        if started:
            ray.shutdown()


class _Progress:
    """Live progress with rich: runs done/total, what is running, elapsed, ETA; one line per finished run."""

    def __init__(self, console: Any, total: int, done: int, *, enabled: bool) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.console, self.total, self.done0, self.enabled = console, total, done, enabled
        self.t0 = time.perf_counter()
        self.new = 0
        self.progress = Progress(
            SpinnerColumn(),
            TextColumn("[bold]bench[/]"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"),
            TextColumn("{task.description}"),
            console=console,
            disable=not enabled,
        )
        self.task = self.progress.add_task("", total=total, completed=done, eta="?")

    def __enter__(self) -> _Progress:
        if self.done0:
            self.console.print(f"{self.done0}/{self.total} runs already recorded, skipped (resume).")
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def running(self, specs: list[RunSpec]) -> None:
        self.progress.update(self.task, description="running: " + ", ".join(s.label() for s in specs) if specs else "")

    def in_flight(self, n: int) -> None:
        self.progress.update(self.task, description=f"{n} runs queued/running on Ray")

    def finished(self, spec: RunSpec, rec: dict[str, Any]) -> None:
        self.new += 1
        elapsed = time.perf_counter() - self.t0
        remaining = self.total - self.done0 - self.new
        eta = elapsed / self.new * remaining
        self.progress.update(self.task, advance=1, eta=_fmt_seconds(eta) if remaining else "0s")
        secs = rec.get("timing", {}).get("total_s", 0.0)
        if rec.get("status") == "ok" and self.enabled:
            m = rec["metrics"]
            stages = "/".join(f"{100 * x:.0f}" for x in m["stage_success"])
            rho = m["reward_spearman"]
            self.console.print(
                f"[green]done[/] {spec.label()}: success {100 * m['success']:.0f}% (stages {stages}%), "
                f"return {m['mean_return']:.3f}, rho {'n/a' if rho is None or rho != rho else f'{rho:.2f}'}, {secs:.1f}s"
            )
        elif self.enabled:
            self.console.print(f"[red]failed[/] {spec.label()}: {rec.get('error')}")


def _fmt_seconds(s: float) -> str:
    s = int(round(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"
