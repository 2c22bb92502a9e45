#!/usr/bin/env python
"""Throughput of many envs at once: the batched vector env against one env and against the peers, in ONE run.

What is measured (steps/s in total over all envs, random actions, episodes reset as they end), each as a
ratio to a figure of the same run, with the core count and the ``uptime`` load average beside it:

* ``one``: one ``gym.make`` env (state obs), the reference of the ratios ``vs_one``;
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
* ``cem``: CEM-sim candidate steps/s (``CEMPlanner.plan`` on Push a Ball, default population 32) with
  ``CEMConfig.threads=2`` against ``threads=1`` (goal >= 1.7).

Each figure is the best of ``--rounds`` runs (default 2). The goals (issue 13) assume 2 free cores: with other work on the machine (load average above ~1.5 on 2
cores) the scaling figures say more about the neighbours than about the code; every row carries the load.
Nothing here asserts a time.

Run: ``.venv/bin/python benchmarks/vec_speed.py [--parts state,pixels,cem]`` (about 3 minutes on 2 cores); writes
``benchmarks/vec_speed.csv`` and ``benchmarks/vec_speed.md``.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import os
import time
from collections.abc import Callable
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


def time_single(env_id: str, steps: int, **kwargs) -> float:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    acts = actions_for(env.action_space, steps + 20, 0)
    for a in acts[:20]:  # warm-up (renderer creation, caches)
        env.step(a)
    t = time.perf_counter()
    for a in acts[20:]:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    rate = steps / (time.perf_counter() - t)
    env.close()
    return rate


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


def time_vector(make: Callable[[], object], n: int, steps: int, *, sb3: bool = False) -> float:
    """Total env steps/s of a Gymnasium vector env (``sb3=False``) or an SB3 VecEnv, over ``steps`` env steps."""
    venv = make()
    space = venv.action_space
    single = venv.single_action_space if not sb3 else space
    rounds = max(steps // n, 10)
    acts = actions_for(single, (rounds + 5) * n, 1).reshape(rounds + 5, n, *single.shape)
    if sb3:
        venv.seed(0)
        venv.reset()
    else:
        venv.reset(seed=0)
    for a in acts[:5]:
        venv.step(a)
    t = time.perf_counter()
    for a in acts[5:]:
        venv.step(a)  # both kinds reset finished envs themselves
    rate = rounds * n / (time.perf_counter() - t)
    venv.close()
    return rate


def time_cem(env_id: str, threads: int, plans: int) -> float:
    from stagegym.baselines.planning import CEMConfig, CEMPlanner

    env = gym.make(env_id, reward_type="dense")
    planner = CEMPlanner(env, CEMConfig(threads=threads))
    obs, _ = env.reset(seed=0)
    planner.plan(obs)  # warm-up: builds the twins (threads != 1)
    steps, t = 0, time.perf_counter()
    for _ in range(plans):
        steps += planner.plan(obs).rollout_steps
    rate = steps / (time.perf_counter() - t)
    planner.close()
    env.close()
    return rate


def scaling_table(rows: list[dict], cores: int) -> list[str]:
    """The README's table: per N, the batched env beside its peers, as ratios to one env and to each peer."""
    by = {(r["what"], r["n"]): r for r in rows}
    out = [
        "| envs | one env just before | batched | vs one env | Gymnasium AsyncVectorEnv | SB3 SubprocVecEnv | batched / async | batched / subproc | cores, load |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for n in sorted({r["n"] for r in rows if r["what"] == "batched"}):
        b, a, s = by[("batched", n)], by[("gymnasium async", n)], by[("sb3 subproc", n)]
        one = by[("one env (beside n)", n)]
        out.append(
            f"| {n} | {one['steps_per_s']:,.0f} | {b['steps_per_s']:,.0f} | {b['ratio']:.2f} | {a['steps_per_s']:,.0f} ({a['ratio']:.2f}) | "
            f"{s['steps_per_s']:,.0f} ({s['ratio']:.2f}) | {by[('batched / async', n)]['ratio']:.2f} | "
            f"{by[('batched / subproc', n)]['ratio']:.2f} | {cores}, {b['loadavg_1min']} |"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="stagegym/PushBall-v0")
    ap.add_argument("--steps", type=int, default=2400, help="env steps per state figure")
    ap.add_argument("--pixel-steps", type=int, default=400, help="env steps per pixel figure")
    ap.add_argument("--n", default="2,4,8,16", help="numbers of envs")
    ap.add_argument("--plans", type=int, default=4, help="CEM planning steps per figure")
    ap.add_argument("--rounds", type=int, default=2, help="runs per figure; the best is kept")
    ap.add_argument("--parts", default="state,pixels,cem", help="what to measure: any of state, pixels, cem")
    ap.add_argument("--out", type=Path, default=HERE / "vec_speed.csv")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    if not parts <= {"state", "pixels", "cem"}:
        raise SystemExit(f"--parts takes state, pixels and cem; got {args.parts!r}")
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

    def timed(fn: Callable[[], float]) -> tuple[float, float]:
        """The best rate of ``--rounds`` runs (neighbours on a shared machine only ever slow a run down)."""
        t = time.perf_counter()
        rate = max(fn() for _ in range(args.rounds))
        return rate, time.perf_counter() - t

    ns = [int(x) for x in args.n.split(",")]
    for n in ns if "state" in parts else []:
        if n == ns[0]:
            one, s = timed(lambda: time_single(env_id, args.steps))
            record("one env", 1, one, 1.0, "one env", None, s)
        # the one-env reference again right before each N: the ratios pair neighbouring measurements,
        # so slow changes of the machine's other work cancel
        one, s = timed(lambda: time_single(env_id, args.steps))
        record("one env (beside n)", n, one, 1.0, "one env", None, s)
        batched, s = timed(lambda: time_vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point"), n, args.steps))
        record("batched", n, batched, batched / one, "one env, measured just before", 1.8, s)
        asy, s = timed(lambda: time_vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="async"), n, args.steps))
        record("gymnasium async", n, asy, asy / one, "one env", None, s)
        record("batched / async", n, batched, batched / asy, "gymnasium async, same n", 2.0, 0.0)
        sub, s = timed(lambda: time_vector(lambda: make_vec_env(f"stagegym:{env_id}", n_envs=n, vec_env_cls=SubprocVecEnv), n, args.steps, sb3=True))
        record("sb3 subproc", n, sub, sub / one, "one env", None, s)
        record("batched / subproc", n, batched, batched / sub, "sb3 subproc, same n", 2.0, 0.0)
    for n in ns if "state" in parts else []:
        t0 = time.perf_counter()
        single, main, rest = cpu_split(env_id, n, args.steps)
        est = single / max(main, rest)
        record(f"cpu model: main {main:.0f} / other threads {rest:.0f} / one env {single:.0f} us", n, 1e6 / max(main, rest), est,
               "one env; an estimate for free cores from CPU time, not a measurement", None, time.perf_counter() - t0)  # fmt: skip
    if "state" in parts:
        one_again, s = timed(lambda: time_single(env_id, args.steps))
        record("one env (again)", 1, one_again, one_again / one, "one env, first", None, s)

    pix = {"obs_mode": "pixels", "width": 64, "height": 64}
    for n in (2, 4, 8) if "pixels" in parts else ():
        one_pix, s = timed(lambda: time_single(env_id, args.pixel_steps, **pix))
        record("one pixel env 64x64", n, one_pix, 1.0, "one pixel env", None, s)
        bp, s = timed(lambda: time_vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **pix), n, args.pixel_steps))
        record("batched pixels 64x64", n, bp, bp / one_pix, "one pixel env, measured just before", 1.5, s)
        # spawn: a forked child of a process that has rendered inherits its GL state and hangs (observed)
        spawn = {"vector_kwargs": {"context": "spawn"}}
        ap_, s = timed(lambda: time_vector(lambda: gym.make_vec(env_id, num_envs=n, vectorization_mode="async", **spawn, **pix), n, args.pixel_steps))
        record("gymnasium async pixels 64x64", n, ap_, ap_ / one_pix, "one pixel env", None, s)

    if "cem" in parts:
        c1, s = timed(lambda: time_cem(env_id, 1, args.plans))
        record("cem-sim 1 thread", 1, c1, 1.0, "cem-sim 1 thread", None, s)
        c2, s = timed(lambda: time_cem(env_id, 2, args.plans))
        record("cem-sim 2 threads", 2, c2, c2 / c1, "cem-sim 1 thread", 1.7, s)

    with args.out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    md = args.out.with_suffix(".md")
    busy = max(r["loadavg_1min"] for r in rows)
    lines = [
        f"# Vector env throughput, {env_id} ({date}, {cores} cores, MuJoCo {mujoco.__version__})",
        "",
        f"Best of {args.rounds} runs per figure. Load average (1 min) at the start {start_load}, highest during the run {busy}"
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
