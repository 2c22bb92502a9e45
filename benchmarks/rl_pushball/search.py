"""Which RL agent learns Push a Ball (state observations, dense reward) in a CPU budget? (issue 8, item 4)

Each named configuration below trains one SB3 agent on ``stagegym/PushBall-v0`` (``reward_type="dense"``,
``obs_mode="state"``) with one torch thread and evaluates it every ``eval_every`` env steps on 10
held-out seeds (``EVAL_SEED`` on, never used for training or demonstrations), judged by
``info["is_success"]`` in the standard env (200-step limit, unscaled reward). Wall time counts
everything: demonstrations, warm starts, training and the evaluations.

    python benchmarks/rl_pushball/search.py run sac_x100_demos_bc      # one config, appends to curves.csv
    python benchmarks/rl_pushball/search.py run NAME --seed 1 --final-episodes 50
    python benchmarks/rl_pushball/search.py agent td3-demos --seed 1   # the registered agent, as the bench runs it
    python benchmarks/rl_pushball/search.py plot                       # curves.png from curves.csv
    python benchmarks/rl_pushball/search.py list

Results: ``curves.csv`` (one row per evaluation), ``results.csv`` (one row per run: final success on
the 10 curve seeds and on ``--final-episodes`` further held-out seeds), ``curves.png``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ENV_ID = "stagegym/PushBall-v0"
EVAL_SEED = 777_000  # curve seeds: EVAL_SEED .. EVAL_SEED + 9
FINAL_SEED = 888_000  # final check: FINAL_SEED .. FINAL_SEED + final_episodes - 1
DEMO_SEED = 100_000
CURVE_FIELDS = ["config", "seed", "env_steps", "wall_s", "success", "stage_0", "stage_1", "stage_2", "return"]
RESULT_FIELDS = ["config", "seed", "algo", "env_steps", "wall_s", "curve_success", "final_success", "final_episodes", "best_curve_success", "settings"]


@dataclass
class Config:
    """One agent setting. Steps are online env steps (demonstrations come on top and are counted in wall time)."""

    algo: str = "sac"
    steps: int = 60_000
    wall_s: float = 1800.0
    reward_scale: float = 1.0
    time_limit: int = 200
    control: str = "ee"
    demos: int = 0
    demo_noise: float = 0.1
    bc_steps: int = 0
    critic_steps: int = 0
    value_episodes: int = 0  # PPO: fit the value net to the warm-started policy's returns over this many episodes
    learning_starts: int = 1000
    train_freq: int = 1
    gradient_steps: int = 1
    batch_size: int = 256
    gamma: float = 0.99
    learning_rate: float = 3e-4
    ent_coef: str | float = "auto"
    action_noise: float = 0.1  # TD3 / DDPG exploration (Gaussian sigma)
    net: tuple[int, ...] = (256, 256)
    normalize: bool = False  # standardise observations by the demonstrations' statistics
    eval_every: int = 5000
    extra: dict[str, Any] = field(default_factory=dict)


CONFIGS: dict[str, Config] = {
    # no demonstrations: SB3 defaults but the reward scale and a 100-step time limit, 25 min of wall clock
    "sac_x1": Config(algo="sac", steps=150_000, wall_s=1500, reward_scale=1.0, time_limit=100, eval_every=10_000),
    "sac_x100": Config(algo="sac", steps=150_000, wall_s=1500, reward_scale=100.0, time_limit=100, eval_every=10_000),
    "td3_x100": Config(algo="td3", steps=150_000, wall_s=1500, reward_scale=100.0, time_limit=100, eval_every=10_000),
    # demonstrations in the replay buffer
    "sac_x100_demos": Config(algo="sac", reward_scale=100.0, demos=20, learning_starts=0, time_limit=100),
    # + behaviour-cloning warm start of the actor (and of the critic)
    "sac_x100_demos_bc": Config(
        algo="sac", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, critic_steps=3000, learning_starts=0,
        time_limit=100, eval_every=2500,
    ),
    "td3_x100_demos_bc": Config(
        algo="td3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, critic_steps=3000, learning_starts=0,
        time_limit=100, eval_every=2500,
    ),
    # + a Q-filtered behaviour-cloning term in the actor loss (TD3 + BC, demonstrations kept as an anchor)
    "demotd3_x100": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, critic_steps=0, learning_starts=0,
        time_limit=100, eval_every=2500, extra={"q_filter": True},
    ),
    "demotd3_x100_a05": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0,
        time_limit=100, eval_every=2500, extra={"q_filter": True, "alpha": 0.5},
    ),
    "demotd3_x100_a01": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0,
        time_limit=100, eval_every=2500, extra={"q_filter": True, "alpha": 0.1},
    ),
    # the Q-filter drops ~96 % of the BC term at once (a critic fitted on demonstrations alone rates the
    # actor's own actions above the expert's), so these keep the BC term everywhere
    "demotd3_x100_a05_nofilter": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0,
        time_limit=100, eval_every=2500, extra={"alpha": 0.5, "q_filter": False},
    ),
    "demotd3_x100_a25_nofilter": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0,
        time_limit=100, eval_every=2500, extra={"alpha": 2.5, "q_filter": False},
    ),
    # observations standardised by the demonstrations' statistics (behaviour cloning alone: 25 % -> 50 %)
    "demotd3_norm_a05": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=100, eval_every=2500, extra={"alpha": 0.5, "q_filter": False},
    ),
    # a smaller Q term (the early critic's action gradient is noise) and the critic alone for the first 5k steps
    "demotd3_norm_a005_wait": Config(
        algo="demotd3", steps=20_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=100, eval_every=2500, extra={"alpha": 0.05, "q_filter": False, "actor_start": 5000},
    ),
    "demotd3_norm_a02_wait": Config(
        algo="demotd3", steps=20_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=100, eval_every=2500, extra={"alpha": 0.2, "q_filter": False, "actor_start": 5000},
    ),
    # the actor also pulled towards the frozen cloned actor on every replayed state (Adam makes a small Q term
    # move the actor anyway wherever no demonstration anchors it)
    "demotd3_norm_prior": Config(
        algo="demotd3", steps=20_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=100, eval_every=2500, extra={"alpha": 0.1, "q_filter": False, "actor_start": 3000, "prior_weight": 1.0},
    ),
    "demotd3_norm_prior_a03_n3": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=100, eval_every=2500,
        extra={"alpha": 0.3, "q_filter": False, "actor_start": 3000, "prior_weight": 1.0, "n_steps": 3},
    ),
    "demotd3_norm_prior_a03_n3_d40": Config(
        algo="demotd3", steps=30_000, reward_scale=100.0, demos=40, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=100, eval_every=2500,
        extra={"alpha": 0.3, "q_filter": False, "actor_start": 3000, "prior_weight": 1.0, "n_steps": 3},
    ),
    # PPO from the cloned policy (std 0.1), its value net fitted to that policy's returns first; conservative updates
    "ppo_bc_norm": Config(
        algo="ppo", steps=300_000, wall_s=1500, reward_scale=10.0, demos=20, bc_steps=3000, value_episodes=20, normalize=True,
        time_limit=100, eval_every=10_000, learning_rate=1e-4, extra={"clip_range": 0.1, "n_epochs": 5, "ent_coef": 0.0},
    ),
    # the same with the full 200-step time limit (with 100 steps the slower cloned policy often ran out of
    # time before the retract) and a 25 min budget
    "ppo_bc_norm_t200": Config(
        algo="ppo", steps=1_000_000, wall_s=1500, reward_scale=10.0, demos=20, bc_steps=3000, value_episodes=20, normalize=True,
        time_limit=200, eval_every=20_000, learning_rate=1e-4, extra={"clip_range": 0.1, "n_epochs": 5, "ent_coef": 0.0},
    ),
    # 40 demonstrations (cloning alone: 36 % on 50 seeds), bigger PPO batches, 150-step limit
    "ppo_bc40_norm_t150": Config(
        algo="ppo", steps=1_000_000, wall_s=1500, reward_scale=10.0, demos=40, bc_steps=3000, value_episodes=20, normalize=True,
        time_limit=150, eval_every=20_000, learning_rate=2e-4,
        extra={"n_steps": 4096, "batch_size": 256, "clip_range": 0.2, "n_epochs": 10, "ent_coef": 0.0, "target_kl": 0.03},
    ),
    # the anchored TD3 with 40 demonstrations and a 25 min budget
    "demotd3_norm_prior_d40_25min": Config(
        algo="demotd3", steps=150_000, wall_s=1500, reward_scale=100.0, demos=40, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=150, eval_every=5000,
        extra={"alpha": 0.3, "q_filter": False, "actor_start": 3000, "prior_weight": 1.0, "n_steps": 3},
    ),
    # the warm start alone (no online steps): what the demonstrations give without RL
    "bc20_norm": Config(algo="td3", steps=0, demos=20, bc_steps=3000, learning_starts=0, normalize=True, time_limit=100),
    "bc40_norm": Config(algo="td3", steps=0, demos=40, bc_steps=3000, learning_starts=0, normalize=True, time_limit=100),
    "bc40_norm_t150": Config(algo="demotd3", steps=0, demos=40, bc_steps=3000, learning_starts=0, normalize=True, time_limit=150, reward_scale=100.0),
    "td3_norm_demos_bc": Config(
        algo="td3", steps=30_000, reward_scale=100.0, demos=20, bc_steps=3000, learning_starts=0, normalize=True,
        time_limit=100, eval_every=2500,
    ),
}


def make_env(cfg: Config | None = None):
    """The training env (``cfg`` given: its time limit and reward scale) or the standard evaluation env."""
    import gymnasium as gym

    import stagegym  # noqa: F401
    from stagegym.baselines.sb3_demos import ScaleReward

    if cfg is None:
        return gym.make(ENV_ID, reward_type="dense")
    env = gym.make(ENV_ID, reward_type="dense", control=cfg.control, max_episode_steps=cfg.time_limit)
    return ScaleReward(env, cfg.reward_scale) if cfg.reward_scale != 1.0 else env


def _append(path: Path, fields: list[str], row: dict[str, Any]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        if new:
            w.writeheader()
        w.writerow({k: row.get(k, "") for k in fields})
        fh.flush()
        os.fsync(fh.fileno())


def build_model(cfg: Config, venv, seed: int, demos=None):
    import stable_baselines3 as sb3
    from stable_baselines3.common.noise import NormalActionNoise

    from stagegym.baselines.sb3 import policy_for

    from stagegym.baselines.sb3_demos import DemoTD3, normalizer_policy_kwargs

    cls = DemoTD3 if cfg.algo == "demotd3" else getattr(sb3, cfg.algo.upper())
    kwargs: dict[str, Any] = dict(cfg.extra)
    if cfg.algo == "ppo":
        kwargs = {"n_steps": 2048, "batch_size": 256, "learning_rate": cfg.learning_rate, "gamma": cfg.gamma, **kwargs}
        kwargs.setdefault("policy_kwargs", {"net_arch": list(cfg.net)})
        if cfg.normalize:
            kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], **normalizer_policy_kwargs(demos)}
    else:
        kwargs.update(
            buffer_size=max(cfg.steps + 20_000, 100_000),  # demonstrations are never overwritten
            learning_starts=cfg.learning_starts,
            train_freq=cfg.train_freq,
            gradient_steps=cfg.gradient_steps,
            batch_size=cfg.batch_size,
            gamma=cfg.gamma,
            learning_rate=cfg.learning_rate,
        )
        kwargs.setdefault("policy_kwargs", {"net_arch": list(cfg.net)})
        if cfg.normalize:
            if demos is None:
                raise ValueError("normalize=True takes its statistics from demonstrations: set demos > 0.")
            kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], **normalizer_policy_kwargs(demos)}
        if cfg.algo == "sac":
            kwargs["ent_coef"] = cfg.ent_coef
        else:
            dim = venv.action_space.shape[0]
            kwargs["action_noise"] = NormalActionNoise(np.zeros(dim), cfg.action_noise * np.ones(dim))
    return cls(policy_for(venv.observation_space), venv, seed=seed, device="cpu", verbose=0, **kwargs)


def run(name: str, cfg: Config, seed: int, final_episodes: int, out: Path) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from stagegym.baselines.sb3 import SB3Policy, evaluate_stages
    from stagegym.baselines.sb3_demos import add_demos, bc_warm_start, critic_warm_start, play_expert, value_warm_start

    t0 = time.perf_counter()
    eval_env = make_env()
    curve: list[dict[str, Any]] = []

    def evaluate(model, steps: int) -> float:
        res = evaluate_stages(eval_env, SB3Policy(model), 10, seed=EVAL_SEED)
        row = {"config": name, "seed": seed, "env_steps": steps, "wall_s": round(time.perf_counter() - t0, 1),
               "success": res["success"], "return": round(res["return"], 4)}
        row.update({f"stage_{k}": v for k, v in enumerate(res["stage_success"])})
        curve.append(row)
        _append(out / "curves.csv", CURVE_FIELDS, row)
        print(f"[{name} s{seed}] steps={steps} wall={row['wall_s']}s success={res['success']:.2f} "
              f"stages={res['stage_success']} return={res['return']:.3f}", flush=True)
        return res["success"]

    venv = DummyVecEnv([lambda: Monitor(make_env(cfg))])
    venv.seed(seed)
    demos = play_expert(make_env(cfg), cfg.demos, noise=cfg.demo_noise, seed=DEMO_SEED + 1000 * seed) if cfg.demos else None
    model = build_model(cfg, venv, seed, demos)
    if demos is not None:
        if hasattr(model, "replay_buffer"):
            add_demos(model.replay_buffer, demos)
        if hasattr(model, "set_demos"):
            model.set_demos(demos)
        print(f"[{name}] {len(demos)} demo steps, {demos.successes}/{demos.episodes} successful", flush=True)
        if cfg.bc_steps:
            losses = bc_warm_start(model, demos, steps=cfg.bc_steps, seed=seed)
            print(f"[{name}] BC loss {losses[0]:.4f} -> {losses[-1]:.4f}", flush=True)
        if hasattr(model, "set_prior"):
            model.set_prior()
        if cfg.algo == "ppo":
            if cfg.value_episodes:
                loss = value_warm_start(model, make_env(cfg), episodes=cfg.value_episodes, steps=2000, seed=DEMO_SEED + 1000 * seed + 500)
                print(f"[{name}] value warm start loss {loss:.3f}", flush=True)
        else:
            critic_warm_start(model, cfg.critic_steps, cfg.batch_size)
        evaluate(model, 0)

    class Curve(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = cfg.eval_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += cfg.eval_every
                evaluate(self.model, self.num_timesteps)
            return time.perf_counter() - t0 < cfg.wall_s

    model.learn(cfg.steps, callback=Curve())
    if not curve or curve[-1]["env_steps"] != model.num_timesteps:
        evaluate(model, model.num_timesteps)
    wall = time.perf_counter() - t0
    final = evaluate_stages(eval_env, SB3Policy(model), final_episodes, seed=FINAL_SEED) if final_episodes else None
    settings = {k: v for k, v in dataclasses.asdict(cfg).items() if v != getattr(Config(), k)}
    result = {
        "config": name, "seed": seed, "algo": cfg.algo, "env_steps": model.num_timesteps, "wall_s": round(wall, 1),
        "curve_success": curve[-1]["success"], "best_curve_success": max(r["success"] for r in curve),
        "final_success": "" if final is None else final["success"], "final_episodes": final_episodes,
        "settings": repr(settings),
    }
    _append(out / "results.csv", RESULT_FIELDS, result)
    print(f"[{name} s{seed}] done: {result}", flush=True)
    return result


def run_agent(name: str, seed: int, steps: int, wall_s: float, final_episodes: int, out: Path) -> dict[str, Any]:
    """The registered agent ``name`` through the bench's own path (entry point, ``Budget``, its ``curve``:
    10 episodes every 5k steps on the bench's evaluation seeds ``10_000 + seed`` on), then the final check."""
    import torch

    torch.set_num_threads(1)
    from stagegym.baselines.sb3 import evaluate_stages
    from stagegym.bench.agents import make_agent
    from stagegym.contracts import Budget

    agent = make_agent(name, eval_freq=5000, eval_episodes=10)
    t0 = time.perf_counter()
    agent.learn(make_env, budget=Budget(env_steps=steps, wall_time_s=wall_s), seed=seed)
    wall = time.perf_counter() - t0
    label = f"agent:{name}"
    for point in agent.curve:
        row = {"config": label, "seed": seed, "env_steps": int(point["env_steps"]), "wall_s": "", "success": point["success"],
               "return": round(point["return"], 4), **{f"stage_{k}": point.get(f"stage_{k}_success", "") for k in range(3)}}
        _append(out / "curves.csv", CURVE_FIELDS, row)
    env = make_env()
    final = evaluate_stages(env, agent.policy(env), final_episodes, seed=FINAL_SEED) if final_episodes else None
    result = {
        "config": label, "seed": seed, "algo": name, "env_steps": int(agent.stats["train_steps"]), "wall_s": round(wall, 1),
        "curve_success": agent.curve[-1]["success"] if agent.curve else "",
        "best_curve_success": max((p["success"] for p in agent.curve), default=""),
        "final_success": "" if final is None else final["success"], "final_episodes": final_episodes,
        "settings": repr({"env_steps": steps, "wall_time_s": wall_s, "stats": agent.stats}),
    }
    _append(out / "results.csv", RESULT_FIELDS, result)
    print(f"[{label} s{seed}] done: {result}", flush=True)
    return result


def plot(out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader((out / "curves.csv").open()))
    runs: dict[tuple[str, str], list[dict[str, str]]] = {}
    for r in rows:
        runs.setdefault((r["config"], r["seed"]), []).append(r)
    fig, axes = plt.subplots(1, 2, figsize=(16, 5.5), gridspec_kw={"wspace": 0.75})
    for (name, seed), pts in sorted(runs.items()):
        x = [float(p["env_steps"]) for p in pts]
        y = [float(p["success"]) for p in pts]
        (line,) = axes[0].plot(x, y, marker=".", label=f"{name} (seed {seed})")
        if all(p["wall_s"] for p in pts):  # the bench agent's own curve has no wall clock
            axes[1].plot([float(p["wall_s"]) / 60 for p in pts], y, marker=".", color=line.get_color(), label=f"{name} (seed {seed})")
    axes[0].set_xlabel("online env steps")
    axes[1].set_xlabel("wall clock (min, 1 torch thread)")
    for ax in axes:
        ax.set_ylabel("success on 10 held-out seeds")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle("Push a Ball (state, dense reward): RL agents on a 2-core CPU")
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=110)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("names", nargs="+", choices=sorted(CONFIGS))
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--final-episodes", type=int, default=0)
    r.add_argument("--out", type=Path, default=HERE)
    ag = sub.add_parser("agent", help="run a registered agent (e.g. td3-demos) the way the bench does")
    ag.add_argument("name")
    ag.add_argument("--seed", type=int, default=1)
    ag.add_argument("--steps", type=int, default=100_000)
    ag.add_argument("--wall", type=float, default=1500.0)
    ag.add_argument("--final-episodes", type=int, default=50)
    ag.add_argument("--out", type=Path, default=HERE)
    pl = sub.add_parser("plot")
    pl.add_argument("--out", type=Path, default=HERE)
    sub.add_parser("list")
    args = p.parse_args(argv)
    if args.cmd == "list":
        for name, cfg in CONFIGS.items():
            print(name, {k: v for k, v in dataclasses.asdict(cfg).items() if v != getattr(Config(), k)})
        return 0
    if args.cmd == "plot":
        print(plot(args.out))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    if args.cmd == "agent":
        run_agent(args.name, args.seed, args.steps, args.wall, args.final_episodes, args.out)
        return 0
    for name in args.names:
        run(name, CONFIGS[name], args.seed, args.final_episodes, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
