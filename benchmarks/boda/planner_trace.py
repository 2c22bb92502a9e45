#!/usr/bin/env python
"""Why BODA-guided planning fails: BODA's stage machine traced along planned episodes, against the simulator.

For one task and a fitted BODA model, on held-out seeds:

1. **Stage classifiers at the true stage ends** (held-out expert episodes of ``--data``): how often ``C_s``
   reaches ``alpha`` at the frame the simulator completes stage ``s`` (or within two frames after), and the
   share of the stage's earlier frames on which it already does (premature firing). BODA is only asked once
   ``C_s >= alpha``, so a stage whose classifier never gets there can never be passed.
2. **A correct planned execution** (``cem-sim`` on the simulator's dense reward, an oracle, the Table I
   planner settings): the BODA reward state is scored along the episode (observation only, it does not
   steer), so this says whether BODA *accepts* a planner's successful execution: its passes, on a stage the
   simulator has completed (``on time``), completes within ``EARLY`` steps (``early``) or not (``false``), its
   rejections of completed stages, and the simulator's stage ends BODA never passed (``missed``).
3. **BODA in the loop** (``cem-sim`` planning on the BODA reward, Table I's ``cem-sim + boda``): the same
   counts, and the stages the simulator completed.

Run: ``python benchmarks/boda/planner_trace.py --task PushBall --model runs/boda/boda-PushBall-10.zip``
(``judgement.py`` fits that model; a missing ``--model`` is fitted here on ``--train`` with the default
config; ~5 min for 10 seeds on one core) -> ``planner_trace_<model>.md`` / ``.jsonl``
beside this script (``--out`` elsewhere).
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

import stagegym  # noqa: F401  (registers the ids)
from stagegym.baselines.planning import CEMConfig, CEMPlanner
from stagegym.data import load
from stagegym.wrappers.base import make_reward
from stagegym.wrappers.boda import BODAConfig, BODAReward, BODAWrapper
from stagegym.wrappers.boda import machine

HERE = Path(__file__).resolve().parent
#: the Table I planner (benchmarks/boda_table1.toml)
PLANNER = CEMConfig(population=16, elites=4, horizon=10, replan_every=3, iterations=2, scoring="terminal")
#: a pass this many steps or fewer before the simulator completes the stage counts as early, not false
EARLY = 3


class VerdictLog:
    """Along one episode: the step the simulator completed each stage, and BODA's passes and fails.

    ``record(t, info, out)`` after each step (``out``: BODA's reward output at that frame, or None when
    BODA does not run); a pass is then ``on_time`` (the simulator has completed that stage), ``early`` (it
    does within :data:`EARLY` steps) or ``false``."""

    def __init__(self, info: dict) -> None:
        self.prev = np.asarray(info["stages_done"], bool).copy()
        self.sim_ends: dict[int, int] = {}
        self.passes: list[dict] = []
        self.fails: list[dict] = []

    def record(self, t: int, info: dict, out=None) -> None:
        done = np.asarray(info["stages_done"], bool)
        for k in np.flatnonzero(done & ~self.prev):
            self.sim_ends[int(k)] = t
        self.prev = done.copy()
        if out is None:
            return
        verdict, stage = int(out.extras["judge"][0]), int(out.stage[0])
        if verdict == machine.PASS:
            self.passes.append({"step": t, "stage": stage - 1})
        elif verdict == machine.FAIL:
            self.fails.append({"step": t, "stage": stage, "done": bool(done[stage])})

    def judged(self) -> list[dict]:
        """The passes with their verdict (judged against the whole episode: the simulator may complete a
        stage a step or two after BODA passes it)."""
        for p in self.passes:
            end = self.sim_ends.get(p["stage"])
            p["verdict"] = "false" if end is None or end > p["step"] + EARLY else ("on_time" if end <= p["step"] else "early")
        return self.passes


def classifier_at_ends(model: BODAReward, data: Path) -> list[dict]:
    """Per stage, over the successful held-out experts: C_s >= alpha at the true end, within 2 frames, early."""
    ds = load(data)
    alpha = model.config.alpha
    rows = []
    experts = [ep for ep in ds.episodes if ep.kind == "expert" and ep.success]
    probs = [model.classifiers(ep.pixels, ep.state[:, : model.proprio_dim] if model.proprio_dim else None) for ep in experts]
    for s, name in enumerate(ds.meta.stage_names):
        at, near, early = [], [], []
        for ep, p in zip(experts, probs):
            end = int(ep.stage_ends[s])
            start = 0 if s == 0 else int(ep.stage_ends[s - 1])
            at.append(p[end, s] >= alpha)
            near.append(p[end : end + 3, s].max() >= alpha)
            if end - 2 > start:
                early.append(float(np.mean(p[start : end - 2, s] >= alpha)))
        rows.append({"stage": s, "name": name, "episodes": len(experts), "at_end": float(np.mean(at)),
                     "within_2": float(np.mean(near)), "early": float(np.mean(early)) if early else 0.0,
                     "median_at_end": float(np.median([p[int(ep.stage_ends[s]), s] for ep, p in zip(experts, probs)]))})  # fmt: skip
    return rows


def trace(model: BODAReward, task: str, seed: int, steer: str, max_steps: int) -> dict:
    """One planned episode; BODA's verdicts scored along it and checked against the simulator."""
    base = gym.make(f"stagegym/{task}-v0", obs_mode="pixels", **model.env_kwargs())
    env = make_reward("dense", base) if steer == "dense" else BODAWrapper(base, model)
    planner = CEMPlanner(env, replace(PLANNER, seed=seed))
    state = model.init_state(1)

    def verdicts(obs: np.ndarray):
        """BODA's output on this frame: the wrapper's own when BODA steers, else scored here alongside."""
        nonlocal state
        if steer != "dense":
            return env.last_output
        out, state = model.score({"pixels": obs[None]}, state)
        return out

    obs, info = env.reset(seed=seed)
    out = verdicts(obs)
    log = VerdictLog(info)
    for t in range(1, max_steps + 1):
        obs, _, terminated, truncated, info = env.step(planner(obs))
        out = verdicts(obs)
        log.record(t, info, out)
        if terminated or truncated:
            break
    env.close()
    passes, fails, sim_ends = log.judged(), log.fails, log.sim_ends
    good = {p["stage"] for p in passes if p["verdict"] != "false"}
    count = lambda v: sum(p["verdict"] == v for p in passes)  # noqa: E731
    return {
        "task": task, "seed": seed, "steer": steer, "steps": t, "sim_stages": len(sim_ends), "success": bool(info["is_success"]),
        "passes": len(passes), "on_time": count("on_time"), "early": count("early"), "false_passes": count("false"),
        "fails": len(fails), "fails_on_done": sum(f["done"] for f in fails),
        "missed": sum(1 for k in sim_ends if k not in good), "boda_stages": int(out.stage[0]),
        "events": {"passes": passes, "fails": fails, "sim_ends": sim_ends},
    }  # fmt: skip


def markdown(task: str, model_path: Path, ends: list[dict], runs: list[dict], alpha: float, load_avg: tuple[float, float], variant: str = "boda") -> str:
    lines = [
        f"# BODA traced along planned episodes: {task} (model `{model_path}`, variant `{variant}`, alpha {alpha})",
        "",
        f"Reproduce: `python benchmarks/boda/planner_trace.py --task {task} --model {model_path}"
        + ("" if variant == "boda" else f" --variant {variant}") + "`. Planner: the Table I "
        f"`cem-sim` (population {PLANNER.population}, elites {PLANNER.elites}, horizon {PLANNER.horizon}, "
        f"{PLANNER.iterations} rounds, replanning every {PLANNER.replan_every} steps, terminal scoring). "
        f"{os.cpu_count()} cores, load {load_avg[0]:.2f} at the start, {load_avg[1]:.2f} at the end.",
        "",
        "## Stage classifiers at the simulator's stage ends (held-out experts)",
        "",
        "| stage | episodes | C_s >= alpha at the end | within 2 frames | median C_s at the end | earlier frames already >= alpha |",
        "|---|--:|--:|--:|--:|--:|",
        *[f"| {r['stage']} ({r['name']}) | {r['episodes']} | {100 * r['at_end']:.0f} % | {100 * r['within_2']:.0f} % | "
          f"{r['median_at_end']:.2f} | {100 * r['early']:.0f} % |" for r in ends],  # fmt: skip
        "",
        "## BODA's verdicts along planned episodes",
        "",
        "`dense`: the planner steers by the simulator's dense reward (a correct execution BODA only watches); "
        "`boda`: it steers by the BODA reward. A pass is *on time* when the simulator has completed that stage at "
        f"that step, *early* when it does within {EARLY} steps after, else *false*; *missed*: a stage the simulator "
        "completed that BODA never passed on time or early; *fails on a done stage*: BODA rejected a stage the "
        "simulator had completed.",
        "",
        "| steered by | episodes | simulator: stages done / possible | successes | BODA passes (on time / early / false) | BODA fails (of which on a done stage) | missed stage ends | BODA stages reached |",
        "|---|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for steer in ("dense", "boda"):
        rs = [r for r in runs if r["steer"] == steer]
        if not rs:
            continue
        stages = len(ends)
        lines.append(
            f"| {steer} | {len(rs)} | {sum(r['sim_stages'] for r in rs)} / {stages * len(rs)} | {sum(r['success'] for r in rs)} | "
            f"{sum(r['passes'] for r in rs)} ({sum(r['on_time'] for r in rs)} / {sum(r['early'] for r in rs)} / {sum(r['false_passes'] for r in rs)}) | "
            f"{sum(r['fails'] for r in rs)} ({sum(r['fails_on_done'] for r in rs)}) | {sum(r['missed'] for r in rs)} | "
            f"{sum(r['boda_stages'] for r in rs)} / {stages * len(rs)} |"
        )
    lines += ["", "Per episode: `planner_trace.jsonl` (every pass and fail with its step and stage, and the simulator's stage ends).", ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="PushBall")
    parser.add_argument("--model", type=Path, default=None, help="a fitted BODA model (default runs/boda/boda-TASK-10.zip)")
    parser.add_argument("--data", type=Path, default=None, help="held-out demonstrations (default runs/boda/TASK_heldout.h5)")
    parser.add_argument("--train", type=Path, default=None,
                        help="where a missing --model is fitted, with the default BODAConfig (default runs/boda/TASK_train_10.h5)")
    parser.add_argument("--seeds", type=int, nargs=2, default=[1000, 1010], metavar=("FIRST", "END"), help="planned episodes' seeds [FIRST, END)")
    parser.add_argument("--max-steps", type=int, default=150)
    parser.add_argument("--steer", default="dense,boda")
    parser.add_argument("--experts", type=int, default=None,
                        help="fit a missing --model on the first N experts of --train and all its negatives (as judgement.py does)")
    parser.add_argument("--variant", default="boda", help="boda, boda-A (action module alone) or boda-B (change module alone)")
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model_path = args.model or Path(f"runs/boda/boda-{args.task}_train_10-10.zip")  # judgement.py --demos 10
    data = args.data or Path(f"runs/boda/{args.task}_heldout.h5")
    if not model_path.exists():
        train = args.train or Path(f"runs/boda/{args.task}_train_10.h5")
        print(f"fitting {model_path} on {train} (default BODAConfig)", flush=True)
        ds = load(train)
        if args.experts is not None:
            experts = [i for i, ep in enumerate(ds.episodes) if ep.kind == "expert"][: args.experts]
            ds = ds.select(experts + [i for i, ep in enumerate(ds.episodes) if ep.kind != "expert"])
        BODAReward(BODAConfig(threads=1)).fit(ds).save(model_path)
    model = BODAReward.load(model_path).with_options(variant=args.variant)
    seeds = list(range(*args.seeds))
    taken = {tuple(r) for r in model.train_seeds or []}
    if any(lo <= s <= hi for lo, hi in taken for s in seeds):
        raise SystemExit(f"seeds {args.seeds} overlap the model's training seeds {sorted(taken)}; pick held-out seeds.")
    load0 = os.getloadavg()[0]
    ends = classifier_at_ends(model, data)
    runs = []
    for steer in args.steer.split(","):
        for seed in seeds:
            t0 = time.perf_counter()
            r = trace(model, args.task, seed, steer, args.max_steps)
            runs.append(r)
            print(f"{steer} seed {seed}: sim {r['sim_stages']} stages, BODA {r['on_time']} on time / {r['early']} early / {r['false_passes']} false passes, "
                  f"{r['fails']} fails, {r['missed']} missed ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"planner_trace_{model_path.stem}" + ("" if args.variant == "boda" else f"_{args.variant}")
    with (args.out / f"{stem}.jsonl").open("w") as f:
        for r in runs:
            f.write(json.dumps(r) + "\n")
    md = markdown(args.task, model_path, ends, runs, model.config.alpha, (load0, os.getloadavg()[0]), args.variant)
    (args.out / f"{stem}.md").write_text(md.replace("`planner_trace.jsonl`", f"`{stem}.jsonl`"))
    print(md)


if __name__ == "__main__":
    main()
