#!/usr/bin/env python
"""Teleop-replay on Cloth Fold: the cloth-folding paper's Table III (performed behaviours), Table IV / Fig. 8
(area changed ratio per trial) and its reiteration test (the cloth moved mid-episode), in simulation.

1. Demonstrations: ``--demos`` successful episodes of the scripted operator on the trained cloths (types A-C),
   seeds from ``--train-seed`` on, 64x64 head-camera frames and states (``stagegym demos collect``'s recorder).
2. One :class:`~stagegym.wrappers.teleop.TeleopModel` fitted on them (DCAE, then TDNN).
3. Online generation alone (``P = 0``: the model's prediction is the executed command) on held-out seeds
   (from ``--test-seed``, never a training seed): ``--trials`` per cloth type, trained types A-C and
   untrained D-F. A trial's behaviours are the env's: ``grabbed`` (a hand held the cloth up), ``folded`` (a
   corner lay at the opposite one, released, at some step), ``success`` (also back home with the fold in
   place); its area changed ratio is ``info["area_changed"]`` at the end.
4. Disturbance: on ``--disturb`` trained-cloth seeds the env's ``disturb(shift, yaw)`` moves the whole cloth
   ``--shift`` m (random direction) and turns it up to +-10 deg at step ``--disturb-step``, while the robot
   reaches for it; the same seeds undisturbed are the reference.
5. The scripted operator on the same test seeds, as the ceiling.
6. The reward's held-out quality (:mod:`stagegym.wrappers.quality`: VOC of its progress potential, AUROC of
   episode returns expert vs each mistake of the operator and random actions) on ``--quality`` expert
   episodes and as many negatives, trained cloths, seeds from 70000.

Every trial is appended to ``teleop_table3.jsonl`` at once (resumed by key); ``teleop_table3.md`` and
``teleop_table3.png`` are written from it. Rates carry 95 % Wilson intervals.

Run: ``.venv/bin/python benchmarks/nextage/teleop_table3.py [--trials 8] [--demos 35] [--speedup]``
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ENV_ID = "stagegym/ClothFold-v0"
TRAINED, UNTRAINED = ("A", "B", "C"), ("D", "E", "F")
NOISE = 0.05  #: the operator's default action noise in the demonstrations


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of ``k`` successes in ``n`` trials."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def make_env(cloth: str):
    import gymnasium as gym

    import stagegym  # noqa: F401

    return gym.make(ENV_ID, cloth=cloth, obs_mode="pixels+state")


def run_trial(model, cloth: str, seed: int, *, expert: bool = False, disturb: tuple[int, np.ndarray, float] | None = None, recorder=None) -> dict:
    """One episode of online generation (or of the scripted operator) on ``cloth`` reset with ``seed``
    (``recorder``: a :class:`~stagegym.bench.rollout_video.RolloutRecorder` that sees every frame)."""
    from stagegym.wrappers.teleop import TeleopPolicy

    env = make_env(cloth)
    try:
        obs, info = env.reset(seed=seed)
        if recorder is not None:
            recorder.reset(env, info)
        policy = env.unwrapped.expert(seed=seed) if expert else TeleopPolicy(env, model)
        act = policy.act if expert else policy
        folded = grabbed_at = None
        t0 = time.perf_counter()
        steps = 0
        errors = []
        for steps in range(1, 10_000):
            action = act(obs)
            if not expert and steps > 1:
                errors.append(float(np.mean((env.unwrapped.motor_signals()[:12] - predicted[:12]) ** 2)))
            if not expert:
                predicted = model.motors(policy.state["predicted"])[0]
            obs, reward, terminated, truncated, info = env.step(action)
            if recorder is not None:
                recorder.step(env, float(reward), info)
            if info["grabbed"] and grabbed_at is None:
                grabbed_at = steps
            if info["folded"] and folded is None:
                folded = steps
            if disturb is not None and steps == disturb[0]:
                env.unwrapped.disturb(shift=disturb[1], yaw=disturb[2])
            if terminated or truncated:
                break
        return {
            "grabbed": bool(info["grabbed"]), "folded": folded is not None, "success": bool(info["is_success"]),
            "area_changed": float(info["area_changed"]), "steps": steps, "grabbed_at": grabbed_at, "folded_at": folded,
            "seconds": time.perf_counter() - t0, "motion_mse": float(np.mean(errors)) if errors else None,
        }  # fmt: skip
    finally:
        env.close()


def load_records(path: Path) -> dict[str, dict]:
    out = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # a line cut by a kill
                continue
            out[rec["key"]] = rec
    return out


def append(path: Path, rec: dict) -> None:
    import os

    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, (json.dumps(rec) + "\n").encode())
        os.fsync(fd)
    finally:
        os.close(fd)


def config_overrides(args) -> dict:
    """``--set KEY=VALUE`` pairs as TeleopConfig fields (:func:`stagegym.config_flags.parse_set`), plus the speed-up mode's."""
    from stagegym.config_flags import parse_set
    from stagegym.wrappers.teleop import TeleopConfig

    try:
        pairs = parse_set(TeleopConfig, args.set)
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc
    return {**({"stride": 2, "predictions": 2} if args.speedup else {}), **pairs}


def settings(args) -> list[str]:
    """What sets this run's model apart beyond mode and demonstration count: the demonstrations' action noise
    where it is not the default, then the ``--set`` pairs (part of record keys and file names)."""
    return ([f"noise={args.noise:g}"] if args.noise != NOISE else []) + sorted(args.set) + ([f"retry={args.retry:g}"] if args.retry > 0 else []) + (
        [f"takeover={args.takeover}x{args.takeover_rounds}"] if args.takeover > 0 else []
    )


def variant(args) -> tuple[str, str]:
    """``(tag, label)`` of this run's model: mode, demonstrations and its settings (file names and report sections)."""
    mode = "speedup" if args.speedup else "normal"
    sets = settings(args)
    tag = f"{mode}_{args.demos}" + "".join("_" + p.replace("=", "-") for p in sets)
    return tag, f"{mode} mode, {args.demos} demonstrations" + "".join(", " + p for p in sets)


def fit_model(args):
    from stagegym.data import load
    from stagegym.data.collect import collect
    from stagegym.wrappers.teleop import TeleopConfig, TeleopModel

    data_dir = Path(args.data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    retry = f"_retry{args.retry:g}" if args.retry > 0 else ""
    demos = data_dir / f"demos{args.demos}_s{args.train_seed}{'' if args.noise == NOISE else f'_n{args.noise:g}'}{retry}.h5"
    if not demos.exists() or len(load(demos)) != args.demos:  # a collection cut short keeps what it wrote
        driver = None
        if args.retry > 0:  # the operator's missed-grasp recoveries (FoldOperator's retry)
            from stagegym.envs.nextage.cloth_fold import FoldOperator

            def driver(env):
                return FoldOperator(env, noise=args.noise, retry=args.retry)

        collect(ENV_ID, args.demos, 0, demos, seed=args.train_seed, noise=args.noise, progress=False, env_kwargs={"cloth": "trained"}, overwrite=True,
                driver=driver)  # fmt: skip
    if args.takeover > 0:  # the operator's model first (fitted here if need be), then its takeover rounds
        from teleop_takeover import fit_takeover

        _, base_path, _ = fit_model(argparse.Namespace(**{**vars(args), "takeover": 0}))
        model, path = fit_takeover(base_path, demos, data_dir, episodes=args.takeover, rounds=args.takeover_rounds, noise=args.noise,
                                   log=lambda m: print(m, flush=True))  # fmt: skip
        return model, path, {}
    tag, _ = variant(args)
    path = data_dir / f"teleop_{tag}.zip"
    if path.exists():
        return TeleopModel.load(path), path, {}
    overrides = config_overrides(args)
    t0 = time.perf_counter()
    model = TeleopModel(TeleopConfig(seed=args.seed, **overrides)).fit(load(demos))
    seconds = time.perf_counter() - t0
    model.save(path)
    fit = {"fit_seconds": seconds, "dcae_loss": model.losses["dcae"][-1], "tdnn_loss": model.losses["tdnn"][-1]}
    (data_dir / f"teleop_{tag}.fit.json").write_text(json.dumps(fit))
    return model, path, fit


def reward_quality(model, args, tag: str) -> None:
    """Held-out reward quality of the model (written once per variant next to the data: ``quality_<tag>.md``)."""
    from stagegym.data import load
    from stagegym.data.collect import collect
    from stagegym.wrappers import quality

    out = Path(args.data_dir) / f"quality_{tag}.md"
    if out.exists():
        return
    path = Path(args.data_dir) / f"heldout{args.quality}_s70000.h5"
    if not path.exists() or len(load(path)) != 2 * args.quality:
        collect(ENV_ID, args.quality, args.quality, path, seed=70_000, noise=NOISE, progress=False, env_kwargs={"cloth": "trained"}, overwrite=True)
    report = quality.evaluate(model, load(path), train_seeds=model.train_seeds)
    out.write_text(report.markdown(f"teleop-replay reward, held-out trained-cloth episodes ({tag})"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demos", type=int, default=35)
    ap.add_argument("--train-seed", type=int, default=1000)
    ap.add_argument("--test-seed", type=int, default=60_000, help="first test seed (50000-50202 chose the window and training length)")
    ap.add_argument("--trials", type=int, default=8, help="trials per cloth type (three types per cell)")
    ap.add_argument("--disturb", type=int, default=9, help="disturbed trials (trained cloths)")
    ap.add_argument("--disturb-step", type=int, default=8)
    ap.add_argument("--shift", type=float, default=0.04)
    ap.add_argument("--noise", type=float, default=NOISE, help="the operator's action noise in the demonstrations")
    ap.add_argument("--retry", type=float, default=0.0, help="the share of demonstrations with a missed grasp the operator recovers from (FoldOperator's retry)")
    ap.add_argument("--takeover", type=int, default=0, help="takeover demonstrations per round (teleop_takeover.py) on top of the operator's; 0: none")
    ap.add_argument("--takeover-rounds", type=int, default=1)
    ap.add_argument("--speedup", action="store_true", help="the paper's speed-up mode: demos subsampled by 2, predict twice, execute once")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a TeleopConfig field for the model (repeatable), e.g. lr_schedule=cosine")
    ap.add_argument("--no-expert", action="store_true")
    ap.add_argument("--quality", type=int, default=12, help="held-out expert episodes (and as many negatives) for the reward's quality; 0 skips it")
    ap.add_argument("--videos", action="store_true", help="also film the first trial of each cell and the first disturbed one (mp4 + gif in DATA_DIR/videos)")
    ap.add_argument("--data-dir", default="runs/teleop_table3")
    ap.add_argument("--out", default=str(HERE / "teleop_table3"))
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    model, model_path, _ = fit_model(args)
    mode = "speedup" if args.speedup else "normal"
    tag, label = variant(args)
    sets = "".join("/" + p for p in settings(args))
    jsonl = Path(args.out + ".jsonl")
    done = load_records(jsonl)
    # the operator does not depend on the model: one trial per cloth and seed serves every variant
    operated = {(r["cloth"], r["seed"]) for r in done.values() if r["who"] == "operator" and not r["disturbed"]}
    plan = []
    for types in (TRAINED, UNTRAINED):
        for ti, cloth in enumerate(types):
            for k in range(args.trials):
                plan.append((cloth, args.test_seed + 100 * ti + k, None))
    rng = np.random.default_rng(args.test_seed)
    for k in range(args.disturb):
        cloth, angle = TRAINED[k % 3], rng.uniform(0, 2 * np.pi)
        plan.append((cloth, args.test_seed + 100 * (k % 3) + k // 3, (np.array([np.cos(angle), np.sin(angle)]) * args.shift, rng.uniform(-0.17, 0.17))))
    for cloth, seed, shift in plan:
        runs = [("teleop", False)] + ([] if args.no_expert or shift is not None else [("operator", True)])
        for who, expert in runs:
            key = f"{who}/{mode if not expert else 'operator'}/{args.demos}{sets if not expert else ''}/{cloth}/{seed}/{'moved' if shift is not None else 'still'}"
            if key in done or (expert and (cloth, seed) in operated):
                continue
            disturb = (args.disturb_step, *shift) if shift is not None else None
            rec = run_trial(model, cloth, seed, expert=expert, disturb=disturb)
            rec.update(key=key, who=who, mode=mode if not expert else "operator", variant=label if not expert else "operator", demos=args.demos, cloth=cloth, seed=seed,
                       cell="trained" if cloth in TRAINED else "untrained", disturbed=shift is not None, model=str(model_path))  # fmt: skip
            append(jsonl, rec)
            done[key] = rec
            print(f"{key}: grabbed={rec['grabbed']} folded={rec['folded']} success={rec['success']} area={rec['area_changed']:.3f} steps={rec['steps']}", flush=True)
    if args.quality > 0:
        reward_quality(model, args, tag)
    if args.videos:
        from stagegym.bench.rollout_video import RolloutRecorder

        firsts = [plan[0], plan[3 * args.trials]] + ([plan[6 * args.trials]] if args.disturb else [])
        for cloth, seed, shift in firsts:
            recorder = RolloutRecorder()
            rec = run_trial(model, cloth, seed, disturb=(args.disturb_step, *shift) if shift is not None else None, recorder=recorder)
            stem = f"teleop_{tag}_{cloth}_{seed}{'_moved' if shift is not None else ''}"
            title = f"teleop-replay ({label}), cloth {cloth}{', moved at step %d' % args.disturb_step if shift is not None else ''}: folded={rec['folded']}"
            print(recorder.write(Path(args.data_dir) / "videos", stem, title=title, reward_label="env reward")["mp4"], flush=True)
    from report_table3 import write_report  # noqa: E402  (benchmarks/nextage/report_table3.py)

    write_report(list(done.values()), Path(args.out), Path(args.data_dir))


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(HERE))
    main()
