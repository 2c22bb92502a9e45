#!/usr/bin/env python
"""Throughput of many envs at once: the batched vector env against one env and against the peers, in ONE run.

What is measured (steps/s in total over all envs, random actions, episodes reset as they end), each as a
ratio to a figure of the same run, with the core count and the ``uptime`` load average beside it:

* ``one``: one ``gym.make`` env (state obs), the reference of the ratios ``vs_one``;
* ``raw physics, all cores``: the same model's raw MuJoCo physics of N envs (no env layer) in one
  ``mujoco.batch`` on all cores against one thread: what the machine's cores gave the physics at that
  moment, the bound of the batched figure measured right after it. On the 2-core AMD machine two
  threads of raw physics gave anywhere from 1.0x to 1.95x within minutes (other tenants of the host),
  so a batched figure is to be read against this one;
* ``batched N``: ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` (one process,
  the physics of all N in one ``mujoco.batch`` on one MuJoCo thread per core; pixel frames rendered by one
  worker process per core), N = 2, 4, 8, 16;
* ``async N``: Gymnasium's ``AsyncVectorEnv`` (one subprocess per env), ``subproc N``: SB3's
  ``SubprocVecEnv``; the batched figure divided by theirs is ``batched_vs_peer`` (goal >= 2);
* ``pixels``: one ``obs_mode="pixels"`` 64x64 env against the batched pixel env (goal >= 1.5), and
  Gymnasium's ``AsyncVectorEnv`` of pixel envs beside it;
* ``cpu model``: CPU time per env step of the batched env's calling thread and of its other threads
  against one env's; on free cores a step takes about the larger of the two, so ``one env / larger`` is
  an *estimate* of the batched ratio there, robust to neighbours (labelled as such, not a goal figure);
* ``rows``: the batched env that tracks stages on the batch's rows (the default of the ABB tasks) against the
  same build's per-env tracking (a subclass of the task that overrides its step tracking with itself, so its
  stepped ``MjData`` are copied out and tracked one by one): what the row tracking alone buys, N = 2 ... 16;
* ``cem``: CEM-sim candidate steps/s (``CEMPlanner.plan`` on Push a Ball, default population 32) with
  ``CEMConfig.threads=2`` against ``threads=1`` (goal >= 1.7).

Each ratio is the median over ``--chunks`` (default 5) pairs of alternating chunks: the reference (one
env, or CEM on 1 thread) and the test stay alive side by side and are timed in turn, so a drift of the
machine's speed or a neighbour hits both alike; the rates shown are the medians of the chunks. The goals (issue 13) assume 2 free cores: with other work on the machine (load average above ~1.5 on 2
cores) the scaling figures say more about the neighbours than about the code; every row carries the load.
Nothing here asserts a time.

Run: ``.venv/bin/python benchmarks/vec_speed.py [--parts state,pixels,cem,rows]`` (about 3 minutes on 2 cores); writes
``benchmarks/vec_speed.csv`` and ``benchmarks/vec_speed.md``.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import os
import time
from collections.abc import Callable
from typing import Protocol
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import stagegym  # noqa: E402,F401

HERE = Path(__file__).resolve().parent
COLUMNS = ["date", "env", "what", "n", "steps_per_s", "ratio", "ratio_of", "goal", "meets_goal", "cpu_count", "loadavg_1min", "loadavg_start", "mujoco_version", "seconds"]


def load1() -> float:
    return round(os.getloadavg()[0], 2)


def actions_for(space: gym.Space, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, (count, *space.shape)).astype(space.dtype)


def cpu_split(env_id: str, n: int, steps: int) -> tuple[float, float, float]:
    """CPU microseconds per env step of one env, and of the batched env's calling thread and of its other
    threads; on free cores a step takes about the larger of the two batched figures."""
    env = gym.make(env_id)
    env.reset(seed=0)
    acts = actions_for(env.action_space, steps, 2)
    c = time.thread_time()
    for a in acts:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    single = (time.thread_time() - c) / steps * 1e6
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    rounds = max(steps // n, 10)
    acts = actions_for(venv.single_action_space, rounds * n, 3).reshape(rounds, n, -1)
    venv.step(acts[0])
    c, m = time.process_time(), time.thread_time()
    for a in acts:
        venv.step(a)
    total, main = (time.process_time() - c) / (rounds * n) * 1e6, (time.thread_time() - m) / (rounds * n) * 1e6
    venv.close()
    return single, main, total - main


class Stepper(Protocol):
    """Something to time in chunks, kept alive between them: one env, a vector env or a CEM planner."""

    def chunk(self, steps: int) -> float:
        """Run ``steps`` (env steps, or plans for CEM) and return the rate."""

    def close(self) -> None: ...


class OneEnv:
    def __init__(self, env_id: str, **kwargs) -> None:
        self.env = gym.make(env_id, **kwargs)
        self.env.reset(seed=0)
        self.rng = np.random.default_rng(0)
        self.chunk(20)  # warm-up (renderer creation, caches)

    def chunk(self, steps: int) -> float:
        space = self.env.action_space
        acts = self.rng.uniform(space.low, space.high, (steps, *space.shape)).astype(space.dtype)
        t = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = self.env.step(a)
            if term or trunc:
                self.env.reset()
        return steps / (time.perf_counter() - t)

    def close(self) -> None:
        self.env.close()


class Vector:
    def __init__(self, make: Callable[[], object], n: int, *, sb3: bool = False) -> None:
        self.venv, self.n = make(), n
        self.single = self.venv.action_space if sb3 else self.venv.single_action_space
        if sb3:
            self.venv.seed(0)
            self.venv.reset()
        else:
            self.venv.reset(seed=0)
        self.rng = np.random.default_rng(1)
        self.chunk(5 * n)

    def chunk(self, steps: int) -> float:
        rounds = max(steps // self.n, 5)
        acts = self.rng.uniform(self.single.low, self.single.high, (rounds, self.n, *self.single.shape)).astype(self.single.dtype)
        t = time.perf_counter()
        for a in acts:
            self.venv.step(a)  # both kinds reset finished envs themselves
        return rounds * self.n / (time.perf_counter() - t)

    def close(self) -> None:
        self.venv.close()


class RawPhysics:
    """The hardware's own ceiling: MuJoCo's raw physics of ``n`` envs (no env layer at all), one control
    step of ``frame_skip`` substeps each, in one ``mujoco.batch`` on ``threads`` threads. Each simulation
    starts from a state one seeded env reached after 30 random steps and gets fresh random controls every
    chunk, so the contact load is the env's. ``threads=1`` against ``threads=cores`` in paired chunks is the
    scaling the machine gave the physics at that moment, the bound for every batched figure beside it."""

    def __init__(self, env_id: str, n: int, threads: int) -> None:
        import mujoco.batch

        env = gym.make(env_id).unwrapped
        spec = mujoco.mjtState.mjSTATE_INTEGRATION  # the rows of a mujoco.batch
        states = np.empty((n, mujoco.mj_stateSize(env.model, spec)))
        for i in range(n):
            env.reset(seed=i)
            for a in actions_for(env.action_space, 30, 100 + i):
                env.step(a)
            mujoco.mj_getState(env.model, env.data, states[i], spec)
        self.model, self.frame_skip, self.n = env.model, env.frame_skip, n
        self.batch = mujoco.batch.Batch(self.model, nsim=n, nthread=threads, persistent=True)
        self.batch.state[:] = states
        self.batch.forward(None)
        self.ctrl = self.batch.bind("ctrl")
        self.rng = np.random.default_rng(7)
        lo, hi = self.model.actuator_ctrlrange.T
        self.lo, self.hi = lo, hi
        env.close()
        self.chunk(5 * n)

    def chunk(self, steps: int) -> float:
        rounds = max(steps // self.n, 5)
        self.ctrl[:] = self.rng.uniform(self.lo, self.hi, self.ctrl.shape)
        t = time.perf_counter()
        for _ in range(rounds):
            self.batch.step(None, nstep=self.frame_skip)
        return rounds * self.n / (time.perf_counter() - t)

    def close(self) -> None:
        self.batch = self.ctrl = None


class Cem:
    def __init__(self, env_id: str, threads: int) -> None:
        from stagegym.baselines.planning import CEMConfig, CEMPlanner

        self.env = gym.make(env_id, reward_type="dense")
        self.planner = CEMPlanner(self.env, CEMConfig(threads=threads))
        self.obs, _ = self.env.reset(seed=0)
        self.planner.plan(self.obs)  # warm-up: builds the twins (threads != 1)

    def chunk(self, steps: int) -> float:
        """``steps`` is a number of plans here."""
        done, t = 0, time.perf_counter()
        for _ in range(steps):
            done += self.planner.plan(self.obs).rollout_steps
        return done / (time.perf_counter() - t)

    def close(self) -> None:
        self.planner.close()
        self.env.close()


def per_env_tracked(env_id: str) -> type:
    """The task's env class with its step tracking overridden by itself: the same behaviour, but the batched
    hooks no longer recognise their task's hooks and track each env on its copied-out ``MjData``."""
    cls = gym.envs.registration.load_env_creator(gym.spec(env_id).entry_point)

    def _track_step(self) -> tuple[int, bool]:
        return cls._track_step(self)

    return type(f"{cls.__name__}TrackedPerEnv", (cls,), {"_track_step": _track_step})


class Tracked(Vector):
    """A batched env whose row tracking is as asked (``rows``), checked: a silent fallback would read as no gain."""

    def __init__(self, make: Callable[[], object], n: int, rows: bool) -> None:
        super().__init__(make, n)
        if self.venv.unwrapped._row_tracking != rows:
            raise SystemExit(f"--parts rows: the {'row-tracked' if rows else 'per-env'} batched env is not (row tracking: {not rows})")


def paired(make_ref: Callable[[], Stepper], make_test: Callable[[], Stepper], steps: int, chunks: int) -> tuple[float, float, float]:
    """Median rates of a reference and a test, and the median of their per-pair ratios: both alive side by
    side, timed in ``chunks`` alternating chunks of ``steps`` each, so a drift in the machine's speed (or a
    neighbour) hits both alike. (On this machine the raw physics of one control step once drifted from 241
    to 340 us within two hours.)"""
    ref, test = make_ref(), make_test()
    try:
        pairs = [(ref.chunk(steps), test.chunk(steps)) for _ in range(chunks)]
    finally:
        test.close()
        ref.close()
    r = np.array(pairs)
    return float(np.median(r[:, 0])), float(np.median(r[:, 1])), float(np.median(r[:, 1] / r[:, 0]))


def scaling_table(rows: list[dict], cores: int) -> list[str]:
    """The README's table: per N, the batched env beside its peers, as ratios to one env and to each peer."""
    by = {(r["what"], r["n"]): r for r in rows}
    out = [
        "| envs | one env just before | batched | vs one env | raw physics, all cores vs 1 | Gymnasium AsyncVectorEnv | SB3 SubprocVecEnv | batched / async | batched / subproc | cores, load |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for n in sorted({r["n"] for r in rows if r["what"] == "batched"}):
        b, a, s = by[("batched", n)], by[("gymnasium async", n)], by[("sb3 subproc", n)]
        one = by[("one env (beside n)", n)]
        raw = by.get(("raw physics, all cores", n))
        ceiling = "" if raw is None else f"{raw['ratio']:.2f}"
        out.append(
            f"| {n} | {one['steps_per_s']:,.0f} | {b['steps_per_s']:,.0f} | {b['ratio']:.2f} | {ceiling} | {a['steps_per_s']:,.0f} ({a['ratio']:.2f}) | "
            f"{s['steps_per_s']:,.0f} ({s['ratio']:.2f}) | {by[('batched / async', n)]['ratio']:.2f} | "
            f"{by[('batched / subproc', n)]['ratio']:.2f} | {cores}, {b['loadavg_1min']} |"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="stagegym/PushBall-v0")
    ap.add_argument("--steps", type=int, default=800, help="env steps per chunk of a state figure")
    ap.add_argument("--pixel-steps", type=int, default=160, help="env steps per chunk of a pixel figure")
    ap.add_argument("--n", default="2,4,8,16", help="numbers of envs")
    ap.add_argument("--plans", type=int, default=1, help="CEM planning steps per chunk")
    ap.add_argument("--chunks", type=int, default=5, help="paired chunks per figure; the ratio is their median")
    ap.add_argument("--parts", default="state,pixels,cem", help="what to measure: any of state, pixels, cem, rows (default: the first three)")
    ap.add_argument("--out", type=Path, default=HERE / "vec_speed.csv")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    if not parts <= {"state", "pixels", "cem", "rows"}:
        raise SystemExit(f"--parts takes state, pixels, cem and rows; got {args.parts!r}")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env_id, cores, start_load = args.env, os.cpu_count() or 1, load1()
    date = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    rows: list[dict] = []

    def record(what: str, n: int, rate: float, ratio: float | None, of: str, goal: float | None, seconds: float) -> None:
        row = {
            "date": date, "env": env_id, "what": what, "n": n, "steps_per_s": round(rate, 1),
            "ratio": None if ratio is None else round(ratio, 3), "ratio_of": of,
            "goal": "" if goal is None else f">={goal}", "meets_goal": "" if goal is None or ratio is None else ratio >= goal,
            "cpu_count": cores, "loadavg_1min": load1(), "loadavg_start": start_load,
            "mujoco_version": mujoco.__version__, "seconds": round(seconds, 1),
        }  # fmt: skip
        rows.append(row)
        print(f"{what:>22} n={n:<3} {rate:9.1f} steps/s  ratio {row['ratio']!s:>6} ({of})  goal {row['goal']:>5}  "
              f"[{cores} cores, load {row['loadavg_1min']}]", flush=True)  # fmt: skip

    # pixels and CEM first: the state section's subprocess peers (up to 16 processes) leave the machine
    # loaded for a while after they close. Every ratio is the median of paired, alternating chunks.
    K = args.chunks
    paired_of = f"median of {K} paired chunks"
    pix = {"obs_mode": "pixels", "width": 64, "height": 64}
    # spawn: a forked child of a process that has rendered inherits its GL state and hangs (observed)
    spawn = {"vector_kwargs": {"context": "spawn"}}
    for n in (2, 4, 8) if "pixels" in parts else ():
        t0 = time.perf_counter()
        one_pix, bp, ratio = paired(lambda: OneEnv(env_id, **pix), lambda: Vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **pix), n), args.pixel_steps, K)
        record("one pixel env 64x64", n, one_pix, 1.0, "one pixel env", None, 0.0)
        record("batched pixels 64x64", n, bp, ratio, f"one pixel env, {paired_of}", 1.5, time.perf_counter() - t0)
        t0 = time.perf_counter()
        _, ap_, ratio = paired(lambda: OneEnv(env_id, **pix), lambda: Vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="async", **spawn, **pix), n), args.pixel_steps, K)
        record("gymnasium async pixels 64x64", n, ap_, ratio, f"one pixel env, {paired_of}", None, time.perf_counter() - t0)

    if "cem" in parts:
        t0 = time.perf_counter()
        c1, c2, ratio = paired(lambda: Cem(env_id, 1), lambda: Cem(env_id, 2), args.plans, K)
        record("cem-sim 1 thread", 1, c1, 1.0, "cem-sim 1 thread", None, 0.0)
        record("cem-sim 2 threads", 2, c2, ratio, f"cem-sim 1 thread, {paired_of}", 1.7, time.perf_counter() - t0)

    ns = [int(x) for x in args.n.split(",")]
    if "rows" in parts:
        from stagegym.envs.vector import StageVectorEnv

        per_env = per_env_tracked(env_id)
        steps_cap = gym.spec(env_id).max_episode_steps
        for n in ns:
            t0 = time.perf_counter()
            each, on_rows, ratio = paired(
                lambda: Tracked(lambda: StageVectorEnv(per_env, n, max_episode_steps=steps_cap), n, rows=False),
                lambda: Tracked(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point"), n, rows=True),
                args.steps,
                K,
            )
            record("batched, tracked per env", n, each, 1.0, "batched, tracked per env", None, 0.0)
            record("batched, tracked on rows", n, on_rows, ratio, f"batched, tracked per env, {paired_of}", None, time.perf_counter() - t0)
    for n in ns if "state" in parts else []:
        t0 = time.perf_counter()
        _, raw, ceiling = paired(lambda: RawPhysics(env_id, n, 1), lambda: RawPhysics(env_id, n, cores), args.steps, K)
        record("raw physics, all cores", n, raw, ceiling, f"the same raw physics on 1 thread, {paired_of}", None, time.perf_counter() - t0)
        t0 = time.perf_counter()
        one, batched, ratio = paired(lambda: OneEnv(env_id), lambda: Vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point"), n), args.steps, K)
        record("one env (beside n)", n, one, 1.0, "one env", None, 0.0)
        record("batched", n, batched, ratio, f"one env, {paired_of}", 1.8, time.perf_counter() - t0)
        t0 = time.perf_counter()
        _, asy, ratio = paired(lambda: OneEnv(env_id), lambda: Vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="async"), n), args.steps, K)
        record("gymnasium async", n, asy, ratio, f"one env, {paired_of}", None, time.perf_counter() - t0)
        record("batched / async", n, batched, batched / asy, "gymnasium async, same n", 2.0, 0.0)
        t0 = time.perf_counter()
        _, sub, ratio = paired(lambda: OneEnv(env_id), lambda: Vector(lambda: make_vec_env(f"stagegym:{env_id}", n_envs=n, vec_env_cls=SubprocVecEnv), n, sb3=True), args.steps, K)
        record("sb3 subproc", n, sub, ratio, f"one env, {paired_of}", None, time.perf_counter() - t0)
        record("batched / subproc", n, batched, batched / sub, "sb3 subproc, same n", 2.0, 0.0)
    for n in ns if "state" in parts else []:
        t0 = time.perf_counter()
        single, main, rest = cpu_split(env_id, n, args.steps)
        est = single / max(main, rest)
        record(f"cpu model: main {main:.0f} / other threads {rest:.0f} / one env {single:.0f} us", n, 1e6 / max(main, rest), est,
               "one env; an estimate for free cores from CPU time, not a measurement", None, time.perf_counter() - t0)  # fmt: skip

    with args.out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    md = args.out.with_suffix(".md")
    busy = max(r["loadavg_1min"] for r in rows)
    lines = [
        f"# Vector env throughput, {env_id} ({date}, {cores} cores, MuJoCo {mujoco.__version__})",
        "",
        f"Each ratio is the median over {K} pairs of alternating chunks (reference and test alive side by side). "
        f"Load average (1 min) at the start {start_load}, highest during the run {busy}"
        + (" — above 1.5 on 2 cores: other work shared the machine, the scaling figures are low bounds." if busy > 1.5 else "."),
        "",
        "| what | n | steps/s | ratio | of | goal | met | cores | load |",
        "|---|---:|---:|---:|---|---|---|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['what']} | {r['n']} | {r['steps_per_s']:.0f} | {r['ratio']} | {r['ratio_of']} | {r['goal']} | {r['meets_goal']} | {r['cpu_count']} | {r['loadavg_1min']} |")
    if "state" in parts:
        lines += ["", "Scaling (total env steps/s, ratios in brackets):", ""] + scaling_table(rows, cores)
    md.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out} and {md}")


if __name__ == "__main__":
    main()
