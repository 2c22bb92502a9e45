#!/usr/bin/env python
"""Cloth Fold throughput during whole folds, against the same scene's raw physics, on one core.

For each grasp mode and seed the scripted operator plays one episode (grasp, carry, lay, return home), recorded as
states, actions and the controls the env wrote. Then, in the same run:

* ``env``: ``env.step`` (state observation) replays the actions from the first recorded state, timed;
* ``env_px``: the same with a 64x64 head-camera pixel observation;
* ``raw``: for every recorded state (restored untimed), ``mujoco.mj_step(model, data, nstep=frame_skip)`` with that
  step's controls, timed: the MuJoCo work of the same scene with the same contacts.

``ratio`` = env steps/s / raw steps/s; ``realtime`` = simulated seconds per wall-clock second of ``env.step``
(0.1 s per step). Goal (issue): >= 4x real time on one core with state observations. Nothing is asserted; the
CSV keeps every run with the load average (a loaded machine slows everything).

Run: ``.venv/bin/python benchmarks/nextage_speed.py`` (about a minute).
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from stagegym.envs.nextage.cloth_fold import ClothFoldEnv  # noqa: E402

HERE = Path(__file__).resolve().parent
GOAL = 4.0


def record(env: ClothFoldEnv, seed: int):
    obs, _ = env.reset(seed=seed)
    op = env.expert(seed=seed)
    states, actions, ctrls = [], [], []
    while True:
        a = op.act(obs)
        states.append(env.get_state())
        actions.append(a)
        obs, _, term, trunc, info = env.step(a)
        ctrls.append(env.data.ctrl.copy())
        if term or trunc or len(actions) >= env.task.max_episode_steps:
            return states, actions, ctrls, bool(info["is_success"])


def replay(env: ClothFoldEnv, seed: int, states: list, actions: list) -> float:
    env.reset(seed=seed)
    env.set_state(states[0])
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return time.perf_counter() - t0


def measure(grasp: str, seeds: list[int]) -> dict:
    env = ClothFoldEnv(grasp=grasp)
    px = ClothFoldEnv(grasp=grasp, obs_mode="pixels", width=64, height=64)
    m, d = env.model, env.data
    env_t = px_t = raw_t = 0.0
    n = successes = 0
    for seed in seeds:
        states, actions, ctrls, ok = record(env, seed)
        successes += ok
        env_t += replay(env, seed, states, actions)
        px_t += replay(px, seed, states, actions)
        n += len(actions)
        for s, c in zip(states, ctrls):
            env.set_state(s)
            d.ctrl[:] = c
            t0 = time.perf_counter()
            mujoco.mj_step(m, d, nstep=env.frame_skip)
            raw_t += time.perf_counter() - t0
    env.close()
    px.close()
    dt = m.opt.timestep * env.frame_skip
    return {
        "grasp": grasp, "episodes": len(seeds), "successes": successes, "steps": n,
        "env_steps_per_s": round(n / env_t, 1), "env_px_steps_per_s": round(n / px_t, 1), "raw_steps_per_s": round(n / raw_t, 1),
        "ratio": round(raw_t / env_t, 3), "realtime": round(n * dt / env_t, 2), "realtime_px": round(n * dt / px_t, 2),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--out", type=Path, default=HERE / "nextage_speed.csv")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    rows = [measure(g, list(range(args.seeds))) for g in ("pinch", "friction")]
    stamp = _dt.datetime.now().isoformat(timespec="seconds")
    new = not args.out.exists()
    with args.out.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["when", "load1", *rows[0]])
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({"when": stamp, "load1": round(load, 2), **r})
    for r in rows:
        status = "meets" if r["realtime"] >= GOAL else "misses"
        print(f"{r['grasp']:8s} env {r['env_steps_per_s']:7.1f} steps/s ({r['realtime']:.2f}x real time, {status} the {GOAL:g}x goal), "
              f"pixels {r['env_px_steps_per_s']:.1f} ({r['realtime_px']:.2f}x), raw physics {r['raw_steps_per_s']:.1f}: ratio {r['ratio']:.2f}"
              f"  [{r['successes']}/{r['episodes']} folds, load {load:.2f}]")  # fmt: skip


if __name__ == "__main__":
    main()
