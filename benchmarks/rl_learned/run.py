"""An RL agent trained on the learned reward, judged by the simulator (Push a Ball, Tetris, Kit Assembly).

``td3-demos`` (``stagegym.baselines.sb3_demos:TD3DemosAgent``) is trained twice with the same budget
(``env_steps=100_000``, ``wall_time_s=1500``, 40 expert demos, one torch thread): once on the simulator's
dense oracle reward, once on the learned ``stage-terminal`` reward (HOG + random forest + the arm's own
state, potential form) in its place. The learned reward reads ``pixels+state`` observations, so the
learned run's env renders the observation camera every step; the agent keeps the ``state`` part
(:class:`~stagegym.baselines.sb3_demos.StateObservation`, outside the reward wrapper), and its
demonstrations are played in that env, so they carry the learned reward too. Both are judged by
``info["is_success"]`` of the standard env on fresh seeds (``FINAL_SEED`` on) never used for training,
demonstrations or fitting the reward.

``--env`` (before the command) picks the task: ``PushBall`` (default), ``Tetris`` or ``KitAssembly``.
Every task uses the same seeds and budget; its files carry its name (below), and the shared CSVs
have an ``env`` column.

    python benchmarks/rl_learned/run.py prepare                 # demos, fit, held-out quality (~1 min)
    python benchmarks/rl_learned/run.py train learned --seed 0  # ~25 min
    python benchmarks/rl_learned/run.py train dense --seed 0    # ~25 min (the oracle)
    python benchmarks/rl_learned/run.py clone --seed 0          # the behaviour-cloned start alone (~1 min)
    python benchmarks/rl_learned/run.py diagnose td3-demos-learned-s0   # a saved agent's episodes under the learned reward
    python benchmarks/rl_learned/run.py plot                    # curves.png
    python benchmarks/rl_learned/run.py all --seeds 0 1         # everything above, in order (~1 h 45 min)
    python benchmarks/rl_learned/run.py --env Tetris prepare    # the same for another task

Files (beside this script; ``<env>`` is the task's short name): ``quality_heldout<seed>-<env>.json``
(``stagegym rewards eval`` of the fitted reward on two held-out sets), ``step_cost-<env>.json`` (env
step time with and without the learned reward), ``results.csv`` (one row per training run),
``curves.csv`` (the agent's own evaluation every 5k steps, 10 episodes on seeds ``10_000 + seed`` on),
``curves-<env>.png``, ``diagnose.csv`` (per fresh-seed episode of a saved agent: ground truth beside
the learned reward's return and stage estimate, and the per-step correlation of the learned reward
with the dense one). Demonstration files, the model and the saved agents
(``td3-demos-<env>-<reward>-s<seed>.zip``) go to ``runs/rl_learned/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
WORK = ROOT / "runs" / "rl_learned"
ENVS = ("PushBall", "Tetris", "KitAssembly")
ENV = "PushBall"  # set by --env
ENV_ID = f"stagegym/{ENV}-v0"
REWARD = "stage-terminal"
#: the reward's training demonstrations (20 expert + 10 negatives, seeds from TRAIN_SEED) and its two
#: held-out sets (12 + 12 each): the reward-quality protocol's seeds (1000 on) and a second draw
TRAIN_SEED = 0
HELDOUT_SEEDS = (1000, 200_000)
FIT = ["--feature", "hog", "--classifier", "rf", "--proprio"]
#: the final check (50 episodes from here) and the seeds the agent itself uses (demos, curve evaluation)
FINAL_SEED = 888_000
FINAL_EPISODES = 50
AGENT_DEMO_SEED = 100_000  # TD3DemosAgent: demos from 100_000 + 1000 * seed
AGENT_EVAL_SEED = 10_000  # SB3Agent's curve: 10_000 + seed on
BUDGET = {"env_steps": 100_000, "wall_time_s": 1500.0, "demos": 40}
MAX_STAGES = 5  # Kit Assembly's; a task with fewer leaves the rest of the stage columns empty
CURVE_FIELDS = ["env", "reward", "seed", "env_steps", "success", "return", *(f"stage_{k}" for k in range(MAX_STAGES))]
RESULT_FIELDS = [
    "env", "reward", "seed", "env_steps", "wall_s", "steps_per_s", "demo_successes", "demo_return", "curve_first",
    "final_success", "final_episodes", "final_stage_success", "curve_last", "curve_best", "model_path", "date",
]  # fmt: skip


DIAGNOSE_FIELDS = [
    "env", "agent", "reward_options", "episode_seed", "success", "true_stage", "learned_stage", "learned_potential",
    "learned_return", "dense_return", "length", "step_corr",
]  # fmt: skip


def migrate() -> None:
    """Bring the CSVs beside this script to the current columns (see :func:`_migrate`)."""
    for name, fields in (("results.csv", RESULT_FIELDS), ("curves.csv", CURVE_FIELDS), ("diagnose.csv", DIAGNOSE_FIELDS)):
        _migrate(HERE / name, fields)


def set_env(name: str) -> None:
    """Point the script at task ``name`` (one of ENVS)."""
    global ENV, ENV_ID
    if name not in ENVS:
        raise SystemExit(f"unknown --env {name!r}; one of {', '.join(ENVS)}")
    ENV, ENV_ID = name, f"stagegym/{name}-v0"


def model_path() -> Path:
    return WORK / f"{REWARD}-{ENV}.zip"


def agent_path(reward: str, seed: int) -> Path:
    return WORK / f"td3-demos-{ENV}-{reward}-s{seed}.zip"


def quality_path(seed: int) -> Path:
    return HERE / f"quality_heldout{seed}-{ENV}.json"


def _cli(*args: str) -> None:
    cmd = [sys.executable, "-m", "stagegym.cli", *args]
    print("+", " ".join(args), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def _seed_ranges(path: Path) -> list[list[int]]:
    from stagegym.data import read_seed_ranges

    return [list(map(int, r)) for r in read_seed_ranges(path)]


def _overlaps(ranges: list[list[int]], lo: int, hi: int) -> bool:
    return any(a <= hi and lo <= b for a, b in ranges)


def prepare(seeds: list[int]) -> None:
    """Collect the reward's demonstrations, fit it, judge it on both held-out sets, time its step cost."""
    WORK.mkdir(parents=True, exist_ok=True)
    train = WORK / f"train-{ENV}.h5"
    if not train.exists():
        _cli("demos", "collect", ENV_ID, "-n", "20", "-m", "10", "--seed", str(TRAIN_SEED), "--out", str(train), "--no-progress")
    ranges = _seed_ranges(train)
    # the reward never saw a seed the agent is judged on or seeded with
    forbidden = [(FINAL_SEED, FINAL_SEED + FINAL_EPISODES - 1), (777_000, 777_009)]
    forbidden += [(AGENT_DEMO_SEED + 1000 * s, AGENT_DEMO_SEED + 1000 * s + BUDGET["demos"] - 1) for s in seeds]
    forbidden += [(AGENT_EVAL_SEED + s, AGENT_EVAL_SEED + s + 9) for s in seeds]
    bad = [f for f in forbidden if _overlaps(ranges, *f)]
    if bad:
        raise SystemExit(f"the reward's training seeds {ranges} overlap the agent's seeds {bad}")
    if not model_path().exists():
        _cli("rewards", "fit", REWARD, "--data", str(train), "--out", str(model_path()), *FIT)
    for seed in HELDOUT_SEEDS:
        held = WORK / f"heldout{seed}-{ENV}.h5"
        if not held.exists():
            _cli("demos", "collect", ENV_ID, "-n", "12", "-m", "12", "--seed", str(seed), "--out", str(held),
                 "--disjoint-from", str(train), "--no-progress")  # fmt: skip
        out = quality_path(seed)
        _cli("rewards", "eval", str(model_path()), "--data", str(held), "--ladder-noise", "0.3,1", "--ladder-episodes", "3",
             "--json", str(out), "--plot", str(WORK / f"quality_heldout{seed}-{ENV}.png"), "--curves", str(WORK / f"quality_heldout{seed}-{ENV}.curves.png"),
             "--threads", "1")  # fmt: skip
        doc = json.loads(out.read_text())
        doc["train_seeds"], doc["heldout_seeds"] = ranges, _seed_ranges(held)
        out.write_text(json.dumps(doc, indent=1))
    (HERE / f"step_cost-{ENV}.json").write_text(json.dumps(step_cost(), indent=1))


class DenseEnv:
    """The dense oracle's env factory: ``gym.make(env_id, reward_type="dense")``, as ``benchmarks/rl_pushball``'s
    ``make_env()`` builds it for Push a Ball."""

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id

    def __call__(self):
        import gymnasium as gym

        import stagegym  # noqa: F401

        return gym.make(self.env_id, reward_type="dense")


def env_factory(reward: str, options: dict[str, Any] | None = None):
    """The training env factory: the learned reward as the bench builds it (``options``: the model's
    run-time scoring options, e.g. ``smoothing``), or the dense oracle (:class:`DenseEnv`)."""
    if reward == "dense":
        return DenseEnv(ENV_ID)
    from stagegym.bench.execute import RunEnvFactory, run_env_kwargs

    kwargs = {"model_path": str(model_path()), **(options or {})}
    return RunEnvFactory(ENV_ID, REWARD, run_env_kwargs({}, REWARD, kwargs), kwargs)


def step_cost(steps: int = 1000) -> dict[str, Any]:
    """Seconds per env step (random actions) with the dense reward and with the learned one."""
    import gymnasium as gym

    out: dict[str, Any] = {"steps": steps}
    for reward in ("dense", "learned"):
        env = env_factory(reward)()
        env.reset(seed=0)
        env.action_space.seed(0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        out[f"{reward}_ms"] = 1000 * (time.perf_counter() - t0) / steps
        out[f"{reward}_obs"] = str(env.observation_space if not isinstance(env.observation_space, gym.spaces.Dict) else list(env.observation_space))
    out["extra_ms"] = out["learned_ms"] - out["dense_ms"]
    return out


def _migrate(path: Path, fields: list[str]) -> None:
    """Rewrite ``path`` with the header ``fields`` if it has another one: rows written before the
    script took ``--env`` are Push a Ball's (``env`` = PushBall); a column they lack is left empty."""
    if not path.exists():
        return
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames == fields:
            return
        rows = list(reader)
    extra = set(reader.fieldnames or []) - set(fields)
    if extra:
        raise SystemExit(f"{path}: columns {sorted(extra)} are not among {fields}; not rewriting it")
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) or ("PushBall" if k == "env" else "") for k in fields})
    tmp.replace(path)


def _append(path: Path, fields: list[str], row: dict[str, Any]) -> None:
    _migrate(path, fields)
    new = not path.exists()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        if new:
            w.writeheader()
        w.writerow({k: row.get(k, "") for k in fields})
        fh.flush()
        os.fsync(fh.fileno())


def train(reward: str, seed: int) -> dict[str, Any]:
    """One run of ``td3-demos`` on ``reward`` (``learned`` or ``dense``) with the oracle's budget, then the
    ground-truth check on the fresh seeds."""
    import gymnasium as gym
    import torch

    torch.set_num_threads(1)
    import stagegym  # noqa: F401
    from stagegym.baselines.sb3 import evaluate_stages
    from stagegym.bench.agents import make_agent
    from stagegym.contracts import Budget

    if reward == "learned" and not model_path().exists():
        raise SystemExit(f"no learned reward at {model_path()}; run `{Path(__file__).name} prepare` first.")
    make_env = env_factory(reward)
    agent = make_agent("td3-demos", eval_freq=5000, eval_episodes=10)
    budget = Budget(env_steps=BUDGET["env_steps"], wall_time_s=BUDGET["wall_time_s"], extras={"demos": BUDGET["demos"]})
    t0 = time.perf_counter()
    agent.learn(make_env, budget=budget, seed=seed)
    wall = time.perf_counter() - t0
    for p in agent.curve:
        _append(HERE / "curves.csv", CURVE_FIELDS, {"env": ENV, "reward": reward, "seed": seed, "env_steps": int(p["env_steps"]), "success": p["success"],
                "return": round(p["return"], 4), **{f"stage_{k}": p.get(f"stage_{k}_success", "") for k in range(MAX_STAGES)}})  # fmt: skip
    agent.model.save(agent_path(reward, seed))  # for looking at its episodes afterwards
    judge = gym.make(ENV_ID, reward_type="dense")  # the standard env: ground truth, state observations
    final = evaluate_stages(judge, agent.policy(judge), FINAL_EPISODES, seed=FINAL_SEED)
    demos = agent.demo_data
    ends = np.flatnonzero(demos.terminated | demos.truncated)
    result = {
        "env": ENV, "reward": reward, "seed": seed, "env_steps": int(agent.stats["train_steps"]), "wall_s": round(wall, 1),
        "steps_per_s": round(agent.stats["train_steps"] / wall, 1), "demo_successes": int(demos.successes),
        "demo_return": round(float(demos.rewards.sum()) / max(len(ends), 1), 3),
        "curve_first": agent.curve[0]["success"] if agent.curve else "",
        "final_success": final["success"], "final_episodes": FINAL_EPISODES,
        "final_stage_success": json.dumps([round(x, 3) for x in final["stage_success"]]),
        "curve_last": agent.curve[-1]["success"] if agent.curve else "", "curve_best": max((p["success"] for p in agent.curve), default=""),
        "model_path": str(model_path().relative_to(ROOT)) if reward == "learned" else "", "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }  # fmt: skip
    _append(HERE / "results.csv", RESULT_FIELDS, result)
    print(f"[{ENV} {reward} s{seed}] {result}", flush=True)
    return result


def clone(seed: int) -> dict[str, Any]:
    """The behaviour-cloned policy alone (no online step), judged the same way: where both runs start."""
    import gymnasium as gym
    import torch

    torch.set_num_threads(1)
    import stagegym  # noqa: F401
    from stagegym.baselines.sb3 import evaluate_stages
    from stagegym.bench.agents import make_agent
    from stagegym.contracts import Budget

    agent = make_agent("td3-demos")
    agent.learn(env_factory("dense"), budget=Budget(env_steps=1, wall_time_s=BUDGET["wall_time_s"], extras={"demos": BUDGET["demos"]}), seed=seed)
    judge = gym.make(ENV_ID, reward_type="dense")
    final = evaluate_stages(judge, agent.policy(judge), FINAL_EPISODES, seed=FINAL_SEED)
    row = {"env": ENV, "reward": "clone", "seed": seed, "env_steps": 0, "final_success": final["success"], "final_episodes": FINAL_EPISODES,
           "final_stage_success": json.dumps([round(x, 3) for x in final["stage_success"]]), "date": time.strftime("%Y-%m-%dT%H:%M:%S")}  # fmt: skip
    _append(HERE / "results.csv", RESULT_FIELDS, row)
    print(f"[{ENV} clone s{seed}] {row}", flush=True)
    return row


def diagnose(names: list[str], options: dict[str, Any] | None = None) -> Path:
    """Each saved agent (``td3-demos-<reward>-s<seed>`` of this task) on the fresh seeds in the learned reward's env:
    per episode the ground truth (success, stages done) beside what the learned reward says (return,
    final potential and stage estimate), so one sees whether it pays the agents' failures."""
    import torch
    from stable_baselines3 import TD3

    torch.set_num_threads(1)
    import stagegym  # noqa: F401
    from stagegym.baselines.sb3 import SB3Policy
    from stagegym.baselines.sb3_demos import StatePolicy

    out = HERE / "diagnose.csv"
    fields = DIAGNOSE_FIELDS
    make_env = env_factory("learned", options)
    for name in names:
        reward, seed = name.removeprefix("td3-demos-").rsplit("-s", 1)
        model = TD3.load(agent_path(reward, int(seed)), device="cpu")
        policy = StatePolicy(SB3Policy(model))
        env = make_env()
        for ep in range(FINAL_EPISODES):
            obs, info = env.reset(seed=FINAL_SEED + ep)
            learned_r, dense_r = [], []
            prev = float(info["potential"])
            while True:
                obs, r, term, trunc, info = env.step(policy(obs))
                learned_r.append(r)
                dense_r.append(float(info["potential"]) - prev)  # the dense oracle's reward of this step
                prev = float(info["potential"])
                if term or trunc:
                    break
            ret, dense, n = float(np.sum(learned_r)), float(np.sum(dense_r)), len(learned_r)
            # how well the per-step learned reward follows the simulator's dense one in this episode
            corr = float(np.corrcoef(learned_r, dense_r)[0, 1]) if n > 2 and np.std(learned_r) > 0 and np.std(dense_r) > 0 else float("nan")
            _append(out, fields, {"env": ENV, "agent": name, "reward_options": json.dumps(options or {}), "episode_seed": FINAL_SEED + ep, "success": int(info["is_success"]), "true_stage": int(info["stage"]),
                                  "learned_stage": info.get("reward_stage", ""), "learned_potential": round(info.get("reward_potential", float("nan")), 4),
                                  "learned_return": round(ret, 4), "dense_return": round(dense, 4), "length": n,
                                  "step_corr": round(corr, 3)})  # fmt: skip
    return out


TITLES = {"PushBall": "Push a Ball", "Tetris": "Tetris", "KitAssembly": "Kit Assembly"}


def plot() -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    migrate()
    rows = [r for r in csv.DictReader((HERE / "curves.csv").open()) if r["env"] == ENV]
    results = [r for r in csv.DictReader((HERE / "results.csv").open()) if r["env"] == ENV] if (HERE / "results.csv").exists() else []
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 5), gridspec_kw={"width_ratios": [3, 2]})
    colors = {"dense": "tab:blue", "learned": "tab:orange"}
    for (reward, seed) in sorted({(r["reward"], r["seed"]) for r in rows}):
        pts = [r for r in rows if r["reward"] == reward and r["seed"] == seed]
        final = [r for r in results if r["reward"] == reward and r["seed"] == seed]
        label = f"{'dense oracle' if reward == 'dense' else 'learned (stage-terminal)'} reward, seed {seed}"
        if final:
            label += f": {100 * float(final[-1]['final_success']):.0f} % on {final[-1]['final_episodes']} fresh seeds"
        ax.plot([float(p["env_steps"]) for p in pts], [float(p["success"]) for p in pts], marker=".", color=colors.get(reward),
                linestyle="-" if seed == "0" else "--", label=label)  # fmt: skip
    ax.set_xlabel("online env steps")
    ax.set_ylabel("ground-truth success, 10 evaluation episodes")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{TITLES[ENV]}: td3-demos on the learned vs the simulator's dense reward\n(same budget: 100k steps / 25 min, 40 demos)")
    # where each run gets to: the fresh-seed check, stage by stage (``info["stages_done"]`` at the episode's end)
    import gymnasium as gym

    import stagegym  # noqa: F401

    env = gym.make(ENV_ID)
    stage_names = list(env.unwrapped.task.stage_names)
    env.close()
    runs = sorted(results, key=lambda r: (int(r["seed"]), ["clone", "learned", "dense"].index(r["reward"])))
    width = 0.8 / max(len(runs), 1)
    for i, r in enumerate(runs):
        vals = json.loads(r["final_stage_success"])
        xs = np.arange(len(vals)) + (i - (len(runs) - 1) / 2) * width
        bx.bar(xs, vals, width, color={"clone": "tab:gray", **colors}.get(r["reward"]), alpha=1.0 if r["seed"] == "0" else 0.55,
               label=f"{r['reward']}, seed {r['seed']}")  # fmt: skip
    bx.set_xticks(range(len(stage_names)), stage_names)
    bx.set_ylim(0, 1.03)
    bx.set_ylabel(f"stage done, {FINAL_EPISODES} fresh seeds")
    bx.grid(alpha=0.3, axis="y")
    bx.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    bx.set_title("final check, per stage")
    fig.tight_layout()
    path = HERE / f"curves-{ENV}.png"
    fig.savefig(path, dpi=110)
    return path


def _pct(x: Any) -> str:
    return f"{100 * float(x):.0f}"


def table() -> str:
    """This task's README tables in Markdown, read from the files the other commands wrote: the learned
    reward's held-out quality, then one row per run (``results.csv``) with the success on the fresh seeds."""
    lines = ["| held-out set | episodes | stage acc. % (per stage) | VOC | AUROC (worst kind) | expert above all | Kendall | EPIC |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for seed in HELDOUT_SEEDS:
        path = quality_path(seed)
        if not path.exists():
            continue
        doc = json.loads(path.read_text())
        h, seeds = doc["heldout"], doc.get("heldout_seeds", [])
        per = " / ".join(f"{100 * v:.1f}" for v in h["stage_accuracy_per_stage"].values())
        lines.append(f"| seeds {seeds[0][0]}-{seeds[-1][1]} | {h['episodes']} | **{100 * h['stage_accuracy']:.1f}** ({per}) | {h['voc']:.2f} | "
                     f"{h['auroc_min']:.2f} | {'yes' if h['expert_above_all'] else 'no'} | {h['kendall']:.2f} | {h['epic']:.2f} |")  # fmt: skip
    stages = next((list(json.loads(quality_path(s).read_text())["heldout"]["stage_accuracy_per_stage"]) for s in HELDOUT_SEEDS if quality_path(s).exists()), [])
    lines[0] = lines[0].replace("(per stage)", f"({' / '.join(stages)})")
    names = {"clone": "clone alone (BC warm start, no RL)", "learned": "**learned** reward", "dense": "**dense** oracle"}
    lines += ["", "| arm (`td3-demos`, 40 demos) | seed | online steps | wall (s) | steps/s | curve best (10 ep.) | success on 50 fresh seeds (" + " / ".join(stages) + ") |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    rows = [r for r in csv.DictReader((HERE / "results.csv").open()) if r["env"] == ENV] if (HERE / "results.csv").exists() else []
    for r in sorted(rows, key=lambda r: (int(r["seed"]), ["clone", "learned", "dense"].index(r["reward"]))):
        stages = " / ".join(_pct(x) for x in json.loads(r["final_stage_success"]))
        capped = " (cap)" if r["wall_s"] and float(r["wall_s"]) >= BUDGET["wall_time_s"] else ""
        best = _pct(r["curve_best"]) + " %" if r["curve_best"] else "-"
        lines.append(f"| {names[r['reward']]} | {r['seed']} | {int(r['env_steps']):,} | {r['wall_s'] or '-'}{capped} | {r['steps_per_s'] or '-'} | "
                     f"{best} | **{_pct(r['final_success'])} %** ({stages}) |")  # fmt: skip
    lines += ["", *diagnose_table()]
    return "\n".join(lines)


def diagnose_table() -> list[str]:
    """``diagnose.csv`` of this task (plain scoring options), per saved agent and per number of stages the
    simulator saw done: what the learned reward says of those fresh-seed episodes."""
    from stagegym.wrappers.quality import auroc

    path = HERE / "diagnose.csv"
    rows = [r for r in csv.DictReader(path.open()) if r["env"] == ENV and json.loads(r["reward_options"] or "{}") == {}] if path.exists() else []
    out = ["| agent | stages done (simulator) | episodes | learned stage at the end (count per stage) | learned final potential | learned return | dense return | steps |",
           "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for agent in sorted({r["agent"] for r in rows}):
        mine = [r for r in rows if r["agent"] == agent]
        for k in sorted({int(r["true_stage"]) for r in mine}):
            sel = [r for r in mine if int(r["true_stage"]) == k]
            mean = lambda c: f"{np.mean([float(r[c]) for r in sel]):.2f}"  # noqa: E731
            counts = np.bincount([int(r["learned_stage"]) for r in sel], minlength=max(int(r["learned_stage"]) for r in mine) + 1)
            out.append(f"| {agent} | {k} | {len(sel)} | {' / '.join(map(str, counts))} | {mean('learned_potential')} | {mean('learned_return')} | "
                       f"{mean('dense_return')} | {np.mean([float(r['length']) for r in sel]):.0f} |")  # fmt: skip
        succ = [float(r["learned_return"]) for r in mine if r["success"] == "1"]
        fail = [float(r["learned_return"]) for r in mine if r["success"] != "1"]
        corr = [float(r["step_corr"]) for r in mine if r["step_corr"] not in ("", "nan")]
        out.append(f"| {agent} | *all* | {len(mine)} | AUROC of the learned return, success vs failure: {auroc(succ, fail):.2f} | | | "
                   f"per-step corr. with dense, median: {np.median(corr):.2f} | |")  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="PushBall", choices=ENVS, help="the task (default PushBall)")
    sub = p.add_subparsers(dest="cmd", required=True)
    pr = sub.add_parser("prepare")
    pr.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="agent seeds whose own seeds the reward must avoid")
    t = sub.add_parser("train")
    t.add_argument("reward", choices=("learned", "dense"))
    t.add_argument("--seed", type=int, default=0)
    c = sub.add_parser("clone")
    c.add_argument("--seed", type=int, default=0)
    sub.add_parser("plot")
    sub.add_parser("table", help="print this task's README tables from the files")
    d = sub.add_parser("diagnose")
    d.add_argument("names", nargs="+", help="saved agents, e.g. td3-demos-learned-s1")
    d.add_argument("--option", action="append", default=[], metavar="KEY=JSON", help="a scoring option of the learned reward, e.g. smoothing=5")
    a = sub.add_parser("all")
    a.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = p.parse_args(argv)
    set_env(args.env)
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.cmd == "prepare":
        prepare(args.seeds)
    elif args.cmd == "train":
        train(args.reward, args.seed)
    elif args.cmd == "clone":
        clone(args.seed)
    elif args.cmd == "plot":
        print(plot())
    elif args.cmd == "table":
        print(table())
    elif args.cmd == "diagnose":
        print(diagnose(args.names, {k: json.loads(v) for k, v in (o.split("=", 1) for o in args.option)}))
    else:
        prepare(args.seeds)
        for seed in args.seeds:
            clone(seed)
            train("learned", seed)
            train("dense", seed)
        diagnose([f"td3-demos-{r}-s{s}" for s in args.seeds for r in ("learned", "dense")])
        print(plot())
    return 0


if __name__ == "__main__":
    sys.exit(main())
