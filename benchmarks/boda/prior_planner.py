#!/usr/bin/env python
"""BODA-guided planning around a behaviour clone (``cem-bc``): does staying near the demonstrated motion let
the BODA reward guide CEM where open-loop CEM (Table I's ``cem-sim + boda``, no stage on any task) could not?

Per task: BODA as ``judgement.py`` fits it (``--demos`` demonstrations, default 10, + 24 negatives, seeds from 0; the cached model
of ``runs/boda/``), a behaviour clone on 10 expert demonstrations (seeds from 100000, BC's own), and three
methods on held-out seeds (``--seeds``, from 1000): the clone alone (``bc``), ``cem-bc`` on the BODA reward
(no oracle: BODA's stage machine is the reward state, scored for every candidate from copies of it) and
``cem-bc`` on the simulator's dense potential (an oracle, the planner's reference). Success and stage
success are the simulator's; BODA's passes are checked against it (a pass the simulator does not confirm
within 3 steps is false).

Run: ``python benchmarks/boda/prior_planner.py [--tasks PushBall,Tetris,KitAssembly] [--seeds 1000 1006] [--methods ...]``
-> ``prior_planner.md`` / ``.jsonl`` beside this script. Resumable: episodes already in the jsonl are kept.
``--grip --cache runs/boda_jaw``: BODA with the gripper's state terms (``judgement.py --grip``'s models and data)
-> ``prior_planner_grip.*``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from judgement import data, fitted, variant_tag  # noqa: E402  (the sibling script: the same data and models)
from planner_trace import VerdictLog  # noqa: E402  (the same tally and rule for a pass that is on time)

import stagegym  # noqa: F401
from stagegym.baselines.planning import CEMBCAgent, CEMPlanner
from stagegym.contracts import Budget
from stagegym.wrappers.base import make_reward
from stagegym.wrappers.boda import BODAConfig, BODAWrapper

HERE = Path(__file__).resolve().parent
METHODS = ("bc", "cem-bc+boda", "cem-bc+dense")
MAX_STEPS = {"Tetris": 150, "PushBall": 150, "KitAssembly": 170}


def episode(task: str, method: str, seed: int, model, agent: CEMBCAgent) -> dict:
    """One episode of ``method`` on ``seed``: the simulator's outcome and BODA's verdicts along it."""
    if method == "cem-bc+boda":
        env = BODAWrapper(gym.make(f"stagegym/{task}-v0", **{"obs_mode": "pixels", **model.env_kwargs()}), model)
    else:
        env = make_reward("dense", gym.make(f"stagegym/{task}-v0"))
    if method == "bc":
        act = lambda obs: agent.clone.predict(np.asarray(obs, np.float32))  # noqa: E731
    else:
        act = CEMPlanner(env, replace(agent.config, seed=seed), prior=agent.clone.predict)
    obs, info = env.reset(seed=seed)
    log = VerdictLog(info)
    t = 0
    for t in range(1, MAX_STEPS[task] + 1):
        obs, _, terminated, truncated, info = env.step(act(obs))
        log.record(t, info, env.last_output if method == "cem-bc+boda" else None)
        if terminated or truncated:
            break
    env.close()
    passes = log.judged()
    return {"task": task, "method": method, "seed": seed, "steps": t, "success": bool(info["is_success"]),
            "stages_done": [bool(x) for x in log.prev], "stage": int(info["stage"]),
            "boda_passes": len(passes), "boda_false_passes": sum(p["verdict"] == "false" for p in passes),
            "boda_fails": len(log.fails)}  # fmt: skip


def markdown(rows: list[dict], load: tuple[float, float], cfg, flags: str = "", demos: int = 10) -> str:
    lines = [
        "# BODA-guided CEM around a behaviour clone (`cem-bc`), held-out seeds",
        "",
        f"Reproduce: `python benchmarks/boda/prior_planner.py{flags}`. BODA: {demos} demonstrations + 24 negatives (seeds from 0"
        + ("; its change module also reads the gripper's state terms, `grip=True`" if "--grip" in flags else "")
        + ("; the change module's threshold per stage, `stage_thresholds=True`" if "--stage-thresholds" in flags else "")
        + ("; its stage classifiers also read the arm's state, `proprio=True`" if "--proprio" in flags else "") + "); "
        f"the clone: 10 expert demonstrations (seeds from 100000); planner: population {cfg.population}, elites "
        f"{cfg.elites}, horizon {cfg.horizon}, {cfg.iterations} rounds, replanning every {cfg.replan_every} steps, "
        f"{cfg.scoring} scoring, residual std {cfg.init_std}. S.R.: the mean of the per-stage "
        f"success rates (BODA's definition), by the simulator. {os.cpu_count()} cores, load {load[0]:.2f} at the "
        f"start, {load[1]:.2f} at the end.",
        "",
        "| task | method | episodes | success | S.R. | stages reached, by stage | BODA passes (false) | BODA fails |",
        "|---|---|--:|--:|--:|---|--:|--:|",
    ]
    for task in dict.fromkeys(r["task"] for r in rows):
        for method in METHODS:
            rs = [r for r in rows if r["task"] == task and r["method"] == method]
            if not rs:
                continue
            per_stage = np.mean([r["stages_done"] for r in rs], axis=0)
            boda = (f"{sum(r['boda_passes'] for r in rs)} ({sum(r['boda_false_passes'] for r in rs)})", str(sum(r["boda_fails"] for r in rs)))
            if method != "cem-bc+boda":
                boda = ("–", "–")
            lines.append(
                f"| {task} | `{method}` | {len(rs)} | {100 * np.mean([r['success'] for r in rs]):.0f} % | "
                f"{100 * per_stage.mean():.1f} % | {' / '.join(f'{100 * p:.0f}' for p in per_stage)} | {boda[0]} | {boda[1]} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="PushBall,Tetris,KitAssembly")
    parser.add_argument("--seeds", type=int, nargs=2, default=[1000, 1006], metavar=("FIRST", "END"))
    parser.add_argument("--methods", default=",".join(METHODS), help=f"a subset of {','.join(METHODS)}")
    parser.add_argument("--grip", action="store_true", help="BODA's change module also reads the gripper's state terms (BODAConfig.grip)")
    parser.add_argument("--proprio", action="store_true", help="BODA's stage classifiers also read the arm's own state terms (BODAConfig.proprio)")
    parser.add_argument("--cache", type=Path, default=Path("runs/boda"), help="judgement.py's data and models (default runs/boda)")
    parser.add_argument("--stage-thresholds", action="store_true", help="BODA's change module judges each stage by its own threshold (BODAConfig.stage_thresholds)")
    parser.add_argument("--alpha", type=float, default=None, help="BODA's stage-classifier threshold at run time (default: the model's, 0.9)")
    parser.add_argument("--demos", type=int, default=10, help="BODA's expert demonstrations, from judgement.py's training set of as many (default 10)")
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    methods = [m for m in args.methods.split(",") if m]
    if set(methods) - set(METHODS):
        parser.error(f"--methods: unknown {sorted(set(methods) - set(METHODS))}; known: {', '.join(METHODS)}")
    torch.set_num_threads(1)
    config = BODAConfig(grip=args.grip, proprio=args.proprio, stage_thresholds=args.stage_thresholds)
    tag = variant_tag(config) + ("" if args.demos == 10 else f"_d{args.demos}") + ("" if args.alpha is None else f"_a{args.alpha:g}")
    out = args.out / f"prior_planner{tag}.jsonl"
    rows = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    have = {(r["task"], r["method"], r["seed"]) for r in rows}
    load0 = os.getloadavg()[0]
    for task in args.tasks.split(","):
        train, _ = data(task, args.demos, cache=args.cache)
        model, _ = fitted(task, train, args.demos, config, cache=args.cache)
        if args.alpha is not None:
            model.with_options(alpha=args.alpha)
        seeds = range(*args.seeds)
        taken = [tuple(r) for r in model.train_seeds or []]
        if any(lo <= s <= hi for lo, hi in taken for s in seeds):
            raise SystemExit(f"seeds {args.seeds} overlap BODA's training seeds {taken}; pick held-out seeds.")
        # the agent as the bench builds it: its clone is also the `bc` row (Table I's 2 CEM rounds)
        agent = CEMBCAgent(demos=10)
        agent.learn(lambda: gym.make(f"stagegym/{task}-v0"), budget=Budget(planner_iterations=2, extras={"demos": 10}), seed=0)
        for method in methods:
            for seed in seeds:
                if (task, method, seed) in have:
                    continue
                t0 = time.perf_counter()
                row = episode(task, method, seed, model, agent)
                rows.append(row)
                with out.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                print(f"{task} {method} seed {seed}: stages {row['stage']}, success {row['success']}, BODA passes {row['boda_passes']} "
                      f"(false {row['boda_false_passes']}), fails {row['boda_fails']} ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    flags = (" --grip" if args.grip else "") + (" --proprio" if args.proprio else "") + (" --stage-thresholds" if args.stage_thresholds else "") + ("" if args.cache == Path("runs/boda") else f" --cache {args.cache}")
    flags += "" if methods == list(METHODS) else f" --methods {','.join(methods)}"
    flags += ("" if args.demos == 10 else f" --demos {args.demos}") + ("" if args.alpha is None else f" --alpha {args.alpha:g}")
    md = markdown(rows, (load0, os.getloadavg()[0]), replace(CEMBCAgent.default_config(), iterations=2), flags, args.demos)
    (args.out / f"prior_planner{tag}.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
