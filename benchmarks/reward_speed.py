#!/usr/bin/env python
"""Cost of the stage-terminal reward per env step, as a RATIO to the 64x64 pixel env step of the same run.

For every feature x classifier (``hog``, ``depth``, ``cnn``, ``tcn`` x ``knn``, ``svm``, ``rf``):

* ``fit_s``: seconds to fit the model on a dataset recorded at the start of the run
  (``feature_s`` of it computing the feature over the dataset; a fixed feature is computed once and
  shared by the three classifiers, so its time is reported on each row but paid once);
* ``score_ms``: milliseconds per ``model.score`` of ONE observation (what the wrapper does each
  step: feature, both classifiers, the stage filter);
* ``ratio``: ``score_ms`` / the 64x64 ``obs_mode="pixels"`` env step (``gym.make``). Goal: HOG or
  depth + RF under 0.25 (the reward adds under 25% to a pixel env step);
* ``batched_ms_per_frame``: the same scoring in batches of ``--batch`` consecutive frames, per frame
  (what a vector of envs or offline relabelling pays; the CNN's fair number);
* ``depth_render_extra``: for the depth feature only, the extra cost of making the env with
  ``depth=True`` (depth rendering), as a fraction of the pixel step: part of the price of that feature.

Timing pairs neighbouring chunks: an expert trajectory is recorded untimed, then replayed in chunks
of ``--chunk`` steps on a pixel env and on a pixel+depth env (same seed, same actions, so the same
states), and the reward scores that chunk's observations right after; ``ratio`` is the median over
chunks of score time / pixel-env time. Pairing cancels bursts of other work on a shared machine.
Nothing here asserts a time. Writes ``benchmarks/reward_speed.csv`` (rows appended unless
``--overwrite``) and prints a markdown table.

Run: ``.venv/bin/python benchmarks/reward_speed.py`` (2-4 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import stagegym  # noqa: E402
from stagegym.data import collect, load  # noqa: E402
from stagegym.wrappers.base import _batch  # noqa: E402
from stagegym.wrappers.stage_terminal import StageTerminalConfig, StageTerminalModel  # noqa: E402

GOAL = 0.25
FIELDS = [
    "env_id", "feature", "classifier", "fit_s", "feature_s", "score_ms", "pixel_step_ms", "ratio", "ratio_p25", "ratio_p75",
    "batched_ms_per_frame", "depth_render_extra", "goal", "meets_goal", "train_frames", "chunks", "date", "cpu_count",
    "loadavg_1min", "torch_threads", "python", "stagegym",
]  # fmt: skip


def expert_actions(env_id: str, seeds: list[int]) -> list[tuple[int, np.ndarray]]:
    """Expert trajectories (seed, actions) recorded untimed, replayed in the timed part."""
    env = gym.make(env_id)
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        expert = env.unwrapped.expert(noise=0.05, seed=seed)
        acts = []
        while True:
            a = expert.act(obs)
            acts.append(a)
            obs, _, te, tr, _ = env.step(a)
            if te or tr:
                break
        out.append((seed, np.array(acts)))
    env.close()
    return out


def timed_chunks(env_id: str, trajectories, chunk: int, need_depth: bool):
    """Yield (pixel-env seconds, depth-env seconds, observations) per chunk of ``chunk`` steps."""
    pix = gym.make(env_id, obs_mode="pixels")
    dep = gym.make(env_id, obs_mode="pixels", depth=True) if need_depth else None
    for seed, acts in trajectories:
        pix.reset(seed=seed)
        first = dep.reset(seed=seed)[0] if dep is not None else None
        for i in range(0, len(acts), chunk):
            part = acts[i : i + chunk]
            t0 = time.perf_counter()
            obs_p = [pix.step(a)[0] for a in part]
            t1 = time.perf_counter()
            obs_d = [dep.step(a)[0] for a in part] if dep is not None else None
            t2 = time.perf_counter()
            obs = obs_d if obs_d is not None else [{"pixels": o} for o in obs_p]
            yield t1 - t0, (t2 - t1) if dep is not None else None, obs, (first if i == 0 else None)
    pix.close()
    if dep is not None:
        dep.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="stagegym/PushBall-v0")
    ap.add_argument("--features", default="hog,depth,cnn,tcn")
    ap.add_argument("--classifiers", default="knn,svm,rf")
    ap.add_argument("--episodes", type=int, default=6, help="expert episodes of the training set")
    ap.add_argument("--negatives", type=int, default=3)
    ap.add_argument("--timed-episodes", type=int, default=2, help="expert trajectories replayed for timing")
    ap.add_argument("--chunk", type=int, default=10)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--tcn-steps", type=int, default=100)
    ap.add_argument("--cnn-size", type=int, default=112)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: what one env worker gets)")
    ap.add_argument("--data", type=Path, default=None, help="use this dataset instead of recording one")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("reward_speed.csv"))
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    if args.data is None:
        tmp = Path(tempfile.mkdtemp()) / "bench.h5"
        t0 = time.perf_counter()
        stats = collect(args.env, args.episodes, args.negatives, tmp, seed=1000, max_steps=100, progress=False)
        print(f"recorded {stats.frames} frames in {time.perf_counter() - t0:.1f} s", flush=True)
        args.data = tmp
    ds = load(args.data, expect_env_id=args.env, expect_size=(64, 64))
    trajectories = expert_actions(args.env, [5000 + i for i in range(args.timed_episodes)])
    rows = []
    base_cache: dict[str, tuple[np.ndarray, float]] = {}
    for feat in args.features.split(","):
        kwargs = {"steps": args.tcn_steps} if feat == "tcn" else {"input_size": args.cnn_size} if feat == "cnn" else {}
        for clf in args.classifiers.split(","):
            cfg = StageTerminalConfig(feature=feat, feature_kwargs=kwargs, classifier=clf)
            model = StageTerminalModel(cfg)
            base = None
            if not model.feature.trainable:
                if feat not in base_cache:
                    fr = ds.frames(keys=model._obs_keys())
                    t0 = time.perf_counter()
                    base_cache[feat] = (model.feature.transform_sequence(fr.obs, fr.episode), time.perf_counter() - t0)
                base = base_cache[feat][0]
            t0 = time.perf_counter()
            model.fit(ds, base_features=base)
            fit_s = time.perf_counter() - t0
            feature_s = base_cache[feat][1] if base is not None else model.fit_seconds["feature"]
            if base is not None:
                fit_s += feature_s
            ratios, pix_times, extra, score_times, batched = [], [], [], [], []
            for t_pix, t_dep, obs, first in timed_chunks(args.env, trajectories, args.chunk, "depth" in model._obs_keys()):
                if first is not None:
                    model.reset()
                    model.score(_batch(first))
                t0 = time.perf_counter()
                for o in obs:
                    model.score(_batch(o))
                t_score = time.perf_counter() - t0
                ratios.append(t_score / t_pix)
                pix_times.append(t_pix / len(obs))
                score_times.append(t_score / len(obs))
                if t_dep is not None:
                    extra.append((t_dep - t_pix) / t_pix)
                stacked = {k: np.stack([o[k] for o in obs]) for k in model._obs_keys()}
                t0 = time.perf_counter()
                for i in range(0, len(obs), args.batch):
                    model.score({k: v[i : i + args.batch] for k, v in stacked.items()})
                batched.append((time.perf_counter() - t0) / len(obs))
            q = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
            ratio = statistics.median(ratios)
            row = {
                "env_id": args.env, "feature": feat, "classifier": clf, "fit_s": round(fit_s, 3), "feature_s": round(feature_s, 3),
                "score_ms": round(1e3 * statistics.median(score_times), 4), "pixel_step_ms": round(1e3 * statistics.median(pix_times), 4),
                "ratio": round(ratio, 4), "ratio_p25": round(q[0], 4), "ratio_p75": round(q[2], 4),
                "batched_ms_per_frame": round(1e3 * statistics.median(batched), 4),
                "depth_render_extra": round(statistics.median(extra), 4) if extra else "",
                "goal": f"<{GOAL} (hog/depth + rf)" if clf == "rf" and feat in ("hog", "depth") else "",
                "meets_goal": (ratio < GOAL) if clf == "rf" and feat in ("hog", "depth") else "",
                "train_frames": ds.total_frames, "chunks": len(ratios),
                "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "cpu_count": os.cpu_count(),
                "loadavg_1min": round(os.getloadavg()[0], 2), "torch_threads": torch.get_num_threads(),
                "python": platform.python_version(), "stagegym": stagegym.__version__,
            }  # fmt: skip
            rows.append(row)
            print(f"{feat:5s} {clf:3s} fit {fit_s:6.2f} s  score {row['score_ms']:8.3f} ms/step  ratio {ratio:6.3f}  "
                  f"batched {row['batched_ms_per_frame']:7.3f} ms/frame  (pixel step {row['pixel_step_ms']:.2f} ms)", flush=True)  # fmt: skip
    new = args.overwrite or not args.out.exists()
    with args.out.open("w" if new else "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        if new:
            w.writeheader()
        w.writerows(rows)
    print()
    print("| feature | classifier | fit [s] | score [ms/step] | ratio to pixel step | batched [ms/frame] | depth render extra |")
    print("|---|---|--:|--:|--:|--:|--:|")
    for r in rows:
        print(f"| {r['feature']} | {r['classifier']} | {r['fit_s']:.2f} | {r['score_ms']:.3f} | {r['ratio']:.3f} | "
              f"{r['batched_ms_per_frame']:.3f} | {r['depth_render_extra']} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
