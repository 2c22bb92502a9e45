#!/usr/bin/env python
"""Cost of one MPC-CEM planning step on the simulator against the raw physics it cannot avoid.

For each env and stepping mode of the planner (``lean``: the env's lower-level hooks, the default;
``step``: the scratch env's public ``step``), a real env is reset and driven by the planner for
``--plans`` planning steps (after one untimed warm-up plan). Each planning step (``CEMPlanner.plan``: population x horizon x
iterations candidate steps, CEM bookkeeping included) is timed, and right after it the
*raw reference* of exactly the same physics is timed: for every candidate
``mj_setState`` of the root state, then per control step ``data.ctrl[:] = <the ctrl the controller
produced>`` and ``mj_step(model, data, nstep=frame_skip)`` on a fresh ``MjData`` of the same model.
The ctrl sequences are recorded in an untimed replay of the same candidates, and the raw replay is
checked to end in the same physics state as the planner's rollouts (``replay_exact``). The
reference is timed right after the plan it replays.

``ratio = raw_s / planner_s`` per planning step, the median over the plans (pairing neighbouring
measurements cancels bursts of other work on a shared machine); goal >= 0.7. ``ratio_cpu`` is the
same from this process's CPU time (less sensitive to other work on the machine). The physics state at
the end of the env's control step is bit-identical to that of ``frame_skip`` plain ``mj_step`` calls
(the env splits the last step into mj_step2 now and mj_step1 of the next state, see
``StageEnv._simulate``), so the reference integrates the very same trajectories. Also reported:
``raw_c_s``, the same physics through ``mujoco.rollout`` in C (one thread), the floor for any
Python-driven controller.

Run: ``.venv/bin/python benchmarks/cem_speed.py`` (about 2 minutes on 2 cores); writes
``benchmarks/cem_speed.csv``.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout as mj_rollout  # noqa: E402

import stagegym  # noqa: E402
from stagegym.baselines.planning import CEMConfig, CEMPlanner  # noqa: E402

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
GOAL = 0.7
COLUMNS = [
    "date",
    "env",
    "population",
    "horizon",
    "iterations",
    "planner_s_per_step",
    "raw_s",
    "ratio",
    # context
    "mode",
    "goal",
    "meets_goal",
    "ratio_min",
    "ratio_max",
    "candidate_steps_per_plan",
    "physics_steps_per_plan",
    "ratio_cpu",
    "raw_c_s",
    "ratio_vs_c",
    "replay_exact",
    "plans",
    "mujoco_version",
    "cpu_count",
    "loadavg_1min",
]


class Recorder:
    """Keeps the candidate batches a planner scores (the planner's cost is unchanged: one list append)."""

    def __init__(self, planner: CEMPlanner) -> None:
        self.batches: list[tuple[np.ndarray, np.ndarray]] = []
        inner = planner.score

        def score(root, candidates, *, reward_stage=None):
            self.batches.append((root, candidates))
            return inner(root, candidates, reward_stage=reward_stage)

        planner.score = score


def record_ctrls(planner: CEMPlanner, batches) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[np.ndarray]]:
    """Replay the planner's candidates (untimed) and record, per candidate, the physics root state and
    the ctrl in force in each control step; also the final physics state of each candidate."""
    env = planner.scratch
    m, d = env.model, env.data
    size = mujoco.mj_stateSize(m, STATE_SPEC)
    simulate = env._simulate
    ctrls: list[np.ndarray] = []

    def recording_simulate() -> None:
        ctrls.append(d.ctrl.copy())  # set by the controller for this control step
        simulate()

    env._simulate = recording_simulate
    jobs, finals = [], []
    try:
        for root, candidates in batches:
            for seq in candidates:
                env.set_state(root)
                phys = np.empty(size)
                mujoco.mj_getState(m, d, phys, STATE_SPEC)
                ctrls.clear()
                for a in seq:
                    _, unstable, terminated = env.simulate(a)
                    if unstable or terminated:
                        break
                final = np.empty(size)
                mujoco.mj_getState(m, d, final, STATE_SPEC)
                jobs.append((phys, np.array(ctrls)))
                finals.append(final)
    finally:
        del env._simulate
    return jobs, finals


def raw_python(model: mujoco.MjModel, data: mujoco.MjData, jobs, frame_skip: int) -> tuple[float, float, list[np.ndarray]]:
    """Timed: the same physics with mj_step(nstep=frame_skip) per control step."""
    size = mujoco.mj_stateSize(model, STATE_SPEC)
    step, set_state = mujoco.mj_step, mujoco.mj_setState
    ctrl = data.ctrl
    t0, c0 = time.perf_counter(), time.process_time()
    for phys, ctrls in jobs:
        set_state(model, data, phys, STATE_SPEC)
        for c in ctrls:
            ctrl[:] = c
            step(model, data, nstep=frame_skip)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    finals = []
    for phys, ctrls in jobs[-3:]:  # spot-check the replay against the planner's rollouts
        set_state(model, data, phys, STATE_SPEC)
        for c in ctrls:
            ctrl[:] = c
            step(model, data, nstep=frame_skip)
        out = np.empty(size)
        mujoco.mj_getState(model, data, out, STATE_SPEC)
        finals.append(out)
    return seconds, cpu, finals


def raw_c(model: mujoco.MjModel, data: mujoco.MjData, jobs, frame_skip: int) -> float:
    """Timed: the same physics through mujoco.rollout (C, one thread), grouped by horizon length."""
    by_len: dict[int, list[int]] = {}
    for i, (_, ctrls) in enumerate(jobs):
        by_len.setdefault(len(ctrls), []).append(i)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    prepared = []
    for n, idx in by_len.items():
        init = []
        for i in idx:
            mujoco.mj_setState(model, data, jobs[i][0], STATE_SPEC)
            s = np.empty(mujoco.mj_stateSize(model, full))
            mujoco.mj_getState(model, data, s, full)
            init.append(s)
        ctrl = np.stack([np.repeat(jobs[i][1], frame_skip, axis=0) for i in idx])
        prepared.append((np.stack(init), ctrl))
    t0 = time.perf_counter()
    for init, ctrl in prepared:
        mj_rollout.rollout(model, data, init, ctrl)
    return time.perf_counter() - t0


def bench(env_id: str, mode: str, cfg: CEMConfig, plans: int, seed: int) -> dict:
    env = gym.make(env_id, reward_type="dense")
    obs, _ = env.reset(seed=seed)
    planner = CEMPlanner(env, cfg)
    rec = Recorder(planner)
    model = planner.scratch.model
    data = mujoco.MjData(model)
    frame_skip = planner.scratch.frame_skip
    planner.plan(obs)  # warm-up (first-call allocations)
    rec.batches.clear()
    cpu_ratios: list[float] = []
    ratios, plan_times, raw_times, c_times, exact, cand_steps, phys_steps = [], [], [], [], [], [], []
    for i in range(plans):
        rec.batches.clear()
        t0, c0 = time.perf_counter(), time.process_time()
        result = planner.plan(obs)
        t_plan, c_plan = time.perf_counter() - t0, time.process_time() - c0
        jobs, finals = record_ctrls(planner, rec.batches)
        t_raw, c_raw, raw_finals = raw_python(model, data, jobs, frame_skip)
        cpu_ratios.append(c_raw / c_plan)
        t_c = raw_c(model, data, jobs, frame_skip)
        exact.append(all(np.array_equal(a, b) for a, b in zip(raw_finals, finals[-3:])))
        ratios.append(t_raw / t_plan)
        plan_times.append(t_plan)
        raw_times.append(t_raw)
        c_times.append(t_c)
        cand_steps.append(result.rollout_steps)
        phys_steps.append(sum(len(c) for _, c in jobs) * frame_skip)
        for a in result.actions:  # move the real env on, so the plans see the task's states
            obs, _, terminated, truncated, _ = env.step(a.astype(np.float32))
            if terminated or truncated:
                obs, _ = env.reset(seed=seed + i + 1)
                planner.reset()
                break
    env.close()
    return {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "env": env_id,
        "population": cfg.population,
        "horizon": cfg.horizon,
        "iterations": cfg.iterations,
        "planner_s_per_step": f"{statistics.median(plan_times):.4f}",
        "raw_s": f"{statistics.median(raw_times):.4f}",
        "ratio": f"{statistics.median(ratios):.3f}",
        "mode": mode,
        "goal": f">={GOAL}",
        "meets_goal": statistics.median(ratios) >= GOAL,
        "ratio_min": f"{min(ratios):.3f}",
        "ratio_max": f"{max(ratios):.3f}",
        "candidate_steps_per_plan": int(statistics.median(cand_steps)),
        "physics_steps_per_plan": int(statistics.median(phys_steps)),
        "raw_c_s": f"{statistics.median(c_times):.4f}",
        "ratio_cpu": f"{statistics.median(cpu_ratios):.3f}",
        "ratio_vs_c": f"{statistics.median(c / p for c, p in zip(c_times, plan_times)):.3f}",
        "replay_exact": all(exact),
        "plans": plans,
        "mujoco_version": mujoco.__version__,
        "cpu_count": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "loadavg_1min": f"{os.getloadavg()[0]:.2f}",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", action="append", help="env id (repeatable; default: every stagegym id)")
    parser.add_argument("--modes", default="lean,step", help="comma-separated: lean, step")
    parser.add_argument("--population", type=int, default=CEMConfig.population)
    parser.add_argument("--horizon", type=int, default=CEMConfig.horizon)
    parser.add_argument("--iterations", type=int, default=CEMConfig.iterations)
    parser.add_argument("--plans", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("cem_speed.csv"))
    parser.add_argument("--check", action="store_true", help="exit 1 if a lean row misses the goal")
    args = parser.parse_args(argv)
    env_ids = args.env or stagegym.env_ids()
    rows = []
    for env_id in env_ids:
        for mode in args.modes.split(","):
            cfg = CEMConfig(
                population=args.population, horizon=args.horizon, iterations=args.iterations, lean=mode == "lean", seed=0
            )
            row = bench(env_id, mode, cfg, args.plans, args.seed)
            rows.append(row)
            print(
                f"{env_id:28s} {mode:5s} plan {row['planner_s_per_step']} s  raw {row['raw_s']} s  "
                f"ratio {row['ratio']} ({row['ratio_min']}-{row['ratio_max']}, cpu {row['ratio_cpu']})  C rollout {row['raw_c_s']} s  "
                f"exact replay {row['replay_exact']}",
                flush=True,
            )
    with args.out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {args.out}")
    if args.check and not all(r["meets_goal"] for r in rows if r["mode"] == "lean"):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
