#!/usr/bin/env python
"""Pile Loading throughput while the bucket scoops, against the same scene's raw physics, and the soil update alone.

For each season and seed the scripted operator drives up to the pile; from the first step of its crowd into the
pile, the next ``--steps`` control steps (crowd, scoop, curl, lift: particles spawning, filling, settling) are
recorded as states, actions and the controls the env wrote. Then, in the same run:

* ``env``: ``env.step`` (state observation) replays the actions from the first recorded state, timed;
* ``raw``: for every recorded state (restored untimed), ``mujoco.mj_step(model, data, nstep=frame_skip)`` with
  that step's controls, timed: the MuJoCo work of the same scene with the same particles and contacts;
* ``soil``: for every recorded state (restored untimed), one ``env.soil.update()`` (cut, spawn, merge, repose
  relaxation), timed.

``ratio`` = env steps/s / raw steps/s (frame_skip physics steps each). The env does two soil updates per step.
Goal (issue): >= 150 env steps/s during scooping on this 2-core machine. Nothing is asserted; the CSV keeps
every run (with the load average, since a loaded machine slows everything).

Run: ``.venv/bin/python benchmarks/loader_speed.py`` (about a minute).
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from stagegym.envs.loader.pile_loading import PileLoadingEnv  # noqa: E402

HERE = Path(__file__).resolve().parent
GOAL = 150.0


def record(env: PileLoadingEnv, seed: int, steps: int):
    obs, _ = env.reset(seed=seed)
    op = env.expert(seed=seed)
    while op.phase != "crowd":
        obs, _, term, trunc, _ = env.step(op.act(obs))
        if term or trunc:
            return None
    states, actions, ctrls = [], [], []
    for _ in range(steps):
        a = op.act(obs)
        states.append(env.get_state())
        actions.append(a)
        obs, _, term, trunc, _ = env.step(a)
        ctrls.append(env.data.ctrl.copy())
        if term or trunc:
            break
    return states, actions, ctrls


def measure(season: str, seeds: list[int], steps: int) -> dict:
    env = PileLoadingEnv(season=season)
    m, d = env.model, env.data
    env_t = raw_t = 0.0
    soil_us: list[float] = []
    n_steps = 0
    active: list[int] = []
    for seed in seeds:
        rec = record(env, seed, steps)
        if rec is None:
            continue
        states, actions, ctrls = rec
        env.set_state(states[0])
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        env_t += time.perf_counter() - t0
        n_steps += len(actions)
        for s, c in zip(states, ctrls):
            env.set_state(s)
            active.append(int(env.soil.active.sum()))
            d.ctrl[:] = c
            t0 = time.perf_counter()
            mujoco.mj_step(m, d, nstep=env.frame_skip)
            raw_t += time.perf_counter() - t0
            env.set_state(s)
            t0 = time.perf_counter()
            env.soil.update()
            soil_us.append(1e6 * (time.perf_counter() - t0))
    env_rate, raw_rate = n_steps / env_t, n_steps / raw_t
    return {
        "season": season,
        "steps": n_steps,
        "env_steps_per_s": round(env_rate, 1),
        "raw_steps_per_s": round(raw_rate, 1),
        "ratio": round(env_rate / raw_rate, 3),
        "soil_update_us_median": round(statistics.median(soil_us), 1),
        "soil_update_us_p90": round(float(np.percentile(soil_us, 90)), 1),
        "mean_active_particles": round(float(np.mean(active)), 1),
        "meets_goal": env_rate >= GOAL,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--out", type=Path, default=HERE / "loader_speed.csv")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    stamp = _dt.datetime.now().isoformat(timespec="seconds")
    rows = [measure(s, list(range(args.seeds)), args.steps) for s in ("summer", "autumn", "winter")]
    fields = ["date", "cpus", "load1", *rows[0]]
    new = not args.out.exists()
    with args.out.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({"date": stamp, "cpus": os.cpu_count(), "load1": round(load, 2), **r})
    print(f"{os.cpu_count()} cores, load average {load:.2f} at the start")
    print("| season | env steps/s (scooping) | raw physics steps/s | ratio | soil update (median, p90) | particles | goal >= 150 |")
    print("|---|--:|--:|--:|--:|--:|---|")
    for r in rows:
        print(f"| {r['season']} | {r['env_steps_per_s']:.0f} | {r['raw_steps_per_s']:.0f} | {r['ratio']:.2f} | "
              f"{r['soil_update_us_median']:.0f} us, {r['soil_update_us_p90']:.0f} us | {r['mean_active_particles']:.0f} | "
              f"{'yes' if r['meets_goal'] else 'no'} |")  # fmt: skip


if __name__ == "__main__":
    main()
