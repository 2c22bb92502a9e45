"""BODA scoring cost per step against the bare pixel env step, measured in the same run (ratios, not times).

For one task at 64x64: the env's own ``step`` in ``obs_mode="pixels"`` (physics, controller, render),
then BODA's ``score`` of one frame (the wrapper's per-step cost; the stage machine asks the two Siamese
modules only at stage ends, so both are timed: frames below alpha, and every frame judged), and batched
over ``K`` frames (a planner's candidates) per frame. Overhead = scoring time / env step time; the goal
is under 30 %.

Run: ``python benchmarks/boda_speed.py --model runs/boda/boda-PushBall_train_10-10.zip`` (``judgement.py`` fits it)
-> ``benchmarks/boda_speed.csv`` and ``.md``.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import stagegym  # noqa: F401
from stagegym.wrappers.boda import BODAReward

HERE = Path(__file__).resolve().parent


def best_of(fn, rounds: int, reps: int) -> float:
    """Fastest mean seconds per call of ``fn`` over ``rounds`` rounds of ``reps`` calls."""
    out = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        out.append((time.perf_counter() - t0) / reps)
    return min(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path, default=Path("runs/boda/boda-PushBall_train_10-10.zip"))
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--reps", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_start = os.getloadavg()[0]
    model = BODAReward.load(args.model)
    env = gym.make(model.env_id, obs_mode="pixels", **model.env_kwargs())
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    frames = []

    def env_step() -> None:
        nonlocal obs
        obs, *_rest = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        frames.append(obs)
        if _rest[1] or _rest[2]:
            obs, _ = env.reset()

    step_s = best_of(env_step, args.rounds, args.reps)
    pool = np.stack(frames[-max(args.batch):] * (1 + max(args.batch) // max(len(frames), 1)))[: max(args.batch)]
    rows = [{"what": "env step (pixels, 64x64)", "batch": 1, "us_per_frame": 1e6 * step_s, "overhead": 1.0}]
    for judged in (False, True):
        alpha = 1e-6 if judged else 1 - 1e-6  # every frame judged / none
        model.with_options(alpha=alpha)
        for b in args.batch:
            batch = {"pixels": pool[:b]}
            state = model.init_state(b)
            _, state = model.score(batch, state)  # past the reset frame (it is never judged)
            s = best_of(lambda: model.score(batch, state), args.rounds, max(args.reps // b, 5)) / b
            what = "BODA score, every frame judged" if judged else "BODA score (C_s only, below alpha)"
            rows.append({"what": what, "batch": b, "us_per_frame": 1e6 * s, "overhead": s / step_s})
    load_end = os.getloadavg()[0]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    for r in rows:
        r.update({"load_start": load_start, "load_end": load_end, "cores": os.cpu_count(), "torch": torch.__version__, "commit": commit})
    out_csv = HERE / "boda_speed.csv"
    with out_csv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [
        f"# BODA scoring vs the pixel env step ({model.env_id}, {args.threads} torch thread(s), best of {args.rounds})",
        "",
        "| what | batch | us / frame | overhead vs env step |",
        "|---|---|---|---|",
        *[f"| {r['what']} | {r['batch']} | {r['us_per_frame']:.0f} | {100 * r['overhead']:.1f} % |" for r in rows],
        "",
        f"Goal: under 30 % overhead at 64x64. {os.cpu_count()} cores, load average (1 min) {load_start:.2f} at the start and "
        f"{load_end:.2f} at the end, torch {torch.__version__}, commit {commit}; the ratio is the figure, not the times.",
    ]
    (HERE / "boda_speed.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
