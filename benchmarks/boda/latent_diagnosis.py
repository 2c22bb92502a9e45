#!/usr/bin/env python
"""Why the latent planner (``cem-latent``) completes no stage: its model measured on held-out expert episodes.

For each task, the agent's own ``learn`` (demonstrations + random episodes, the structured latent model
trained for ``--budgets`` seconds each), then on held-out expert episodes (``runs/boda/TASK_heldout.h5``,
seeds from 100,000, never used for training):

* **Multi-step prediction**: from the encoded frame ``z_t`` the dynamics are rolled forward with the
  episode's own actions; the error ``|z^_{t+h} - z_{t+h}|`` is compared with the error of predicting no
  change, ``|z_t - z_{t+h}|``. A ratio of 1 or more at the planner's horizon means the model's rollouts
  tell the planner less than assuming the scene stands still.
* **Goal guidance**: within each stage, the Spearman correlation of the latent distance to that stage's
  goal (the mean encoding of its instruction images) with time (-1: it falls steadily as the expert
  nears the stage end, what a planner needs), and how often the agent's latent stage classifier
  ``exp(-(d / scale)^2)`` reaches the stage loop's alpha at the true stage end.

Run: ``python benchmarks/boda/latent_diagnosis.py [--tasks PushBall,Tetris,KitAssembly] [--budgets 60,300]``
-> ``latent_diagnosis.md`` / ``.jsonl`` beside this script.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from scipy.stats import spearmanr

import stagegym  # noqa: F401  (registers the ids)
from stagegym.baselines.planning.latent import LatentAgentConfig, LatentCEMAgent
from stagegym.contracts import Budget
from stagegym.data import load

HERE = Path(__file__).resolve().parent
HORIZONS = (1, 3, 5, 10)


def diagnose(agent: LatentCEMAgent, data: Path, alpha: float) -> dict:
    ds = load(data)
    model = agent.model
    experts = [ep for ep in ds.episodes if ep.kind == "expert" and ep.success]
    ratios = {h: [] for h in HORIZONS}
    rhos: dict[int, list[float]] = {s: [] for s in range(ds.num_stages)}
    at_end: dict[int, list[bool]] = {s: [] for s in range(ds.num_stages)}
    for ep in experts:
        z, _ = model.encode(ep.pixels)
        acts = torch.as_tensor(ep.actions, dtype=torch.float32)
        for h in HORIZONS:
            starts = np.arange(0, len(ep.actions) - h + 1, 2)
            if not len(starts):
                continue
            window = torch.stack([acts[t : t + h] for t in starts])
            pred = model.predict(torch.as_tensor(z[starts]), window)[:, -1].numpy()
            true = z[starts + h]
            err = np.linalg.norm(pred - true, axis=1)
            still = np.linalg.norm(z[starts] - true, axis=1)
            ratios[h].append(float(np.median(err) / max(float(np.median(still)), 1e-9)))
        ends = ep.stage_ends
        for s in range(ds.num_stages):
            start = 0 if s == 0 else int(ends[s - 1])
            end = int(ends[s])
            d = np.linalg.norm(z[start : end + 1] - agent.goals[s], axis=1)
            if end - start >= 3:
                rhos[s].append(float(spearmanr(np.arange(len(d)), d).statistic))
            at_end[s].append(bool(np.exp(-((d[-1] / agent.scales[s]) ** 2)) >= alpha))
    return {
        "episodes": len(experts),
        "prediction_ratio": {str(h): float(np.median(v)) for h, v in ratios.items() if v},
        "goal_rho": [float(np.median(v)) if v else float("nan") for v in rhos.values()],
        "goal_at_end": [float(np.mean(v)) for v in at_end.values()],
        "stage_names": list(ds.meta.stage_names),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="PushBall,Tetris,KitAssembly")
    parser.add_argument("--budgets", default="60,300", help="training wall time of the latent model, seconds (comma list)")
    parser.add_argument("--env-steps", type=int, default=4096, help="the agent's interaction budget (demonstrations + random episodes)")
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    rows = []
    for task in args.tasks.split(","):
        for seconds in (float(b) for b in args.budgets.split(",")):
            cfg = LatentAgentConfig(train_steps=1_000_000)  # the wall time is the limit
            agent = LatentCEMAgent(cfg)
            t0 = time.perf_counter()
            agent.learn(lambda task=task: gym.make(f"stagegym/{task}-v0"), budget=Budget(env_steps=args.env_steps, wall_time_s=seconds), seed=0)
            fit_s = time.perf_counter() - t0
            alpha = cfg.planner.stage_loop.alpha
            row = {"task": task, "train_s": seconds, "wall_s": fit_s, "gradient_steps": int(agent.stats["gradient_steps"]),
                   "final_loss": float(agent.stats["final_loss"]), "alpha": alpha,
                   **diagnose(agent, Path(f"runs/boda/{task}_heldout.h5"), alpha)}  # fmt: skip
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "stage_names"}), flush=True)
    with (args.out / "latent_diagnosis.jsonl").open("w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    hs = [str(h) for h in HORIZONS]
    lines = [
        "# The latent planner's model on held-out expert episodes",
        "",
        f"Reproduce: `python benchmarks/boda/latent_diagnosis.py --tasks {args.tasks} --budgets {args.budgets}` "
        f"(one torch thread; {os.cpu_count()} cores, load {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end). "
        f"The agent's `learn` with {args.env_steps} env steps of data (4 demonstrations, 4 random episodes) and the "
        "given training time; judged on the successful experts of `runs/boda/TASK_heldout.h5` (seeds from 100,000).",
        "",
        "Prediction error of the dynamics rolled h steps with the true actions, relative to predicting no change "
        "(median over windows and episodes; < 1 is better than standing still):",
        "",
        "| task | training s | gradient steps | " + " | ".join(f"h = {h}" for h in hs) + " |",
        "|---|--:|--:|" + "--:|" * len(hs),
        *[f"| {r['task']} | {r['train_s']:.0f} | {r['gradient_steps']} | " + " | ".join(f"{r['prediction_ratio'].get(h, float('nan')):.2f}" for h in hs) + " |" for r in rows],
        "",
        "Goal guidance per stage: Spearman of the latent distance to the stage's goal with time within the stage "
        "(-1: falls steadily), and the share of true stage ends where the latent stage classifier reaches alpha:",
        "",
        "| task | training s | per stage: rho (share at alpha) |",
        "|---|--:|---|",
        *[f"| {r['task']} | {r['train_s']:.0f} | " + ", ".join(f"{n} {rho:.2f} ({100 * a:.0f} %)" for n, rho, a in zip(r['stage_names'], r['goal_rho'], r['goal_at_end'])) + " |" for r in rows],
        "",
    ]  # fmt: skip
    (args.out / "latent_diagnosis.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
