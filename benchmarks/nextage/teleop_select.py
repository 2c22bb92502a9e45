#!/usr/bin/env python
"""Model selection for teleop-replay on Cloth Fold: TDNN variants on one DCAE, judged on the selection seeds.

Each variant keeps the DCAE (and so the image features and their standardisation) of ``--base``, a model
written by ``teleop_table3.py``, fits a TDNN with the ``--set KEY=VALUE`` TeleopConfig fields on the same
demonstrations, and runs online generation alone (``P = 0``) on seeds ``--test-seed`` on (50000: the
selection seeds, never the test seeds 60000+), ``--trials`` per cloth type; each trial is appended to
``teleop_selection.jsonl`` with the variant's label. The model is saved to ``--data-dir`` as
``teleop_normal_<demos>_noise-<noise>_<sets>.zip``, the name ``teleop_table3.py --set ...`` loads, so the
chosen variant is measured on the test seeds with that script.

Run: ``.venv/bin/python benchmarks/nextage/teleop_select.py --set horizon=4 --set window=19``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from teleop_table3 import TRAINED, UNTRAINED, append, run_trial  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default="runs/teleop_table3/teleop_normal_70_noise-0.15.zip")
    ap.add_argument("--demos", default="runs/teleop_table3/demos70_s1000_n0.15.h5")
    ap.add_argument("--tag", default="normal_70_noise-0.15", help="the base model's tag in teleop_table3.py's file names")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--seed", type=int, default=None, help="the TDNN's seed (default: the base config's)")
    ap.add_argument("--retry", type=float, default=0.0, help="record the demonstrations afresh with the operator's missed-grasp recoveries in this share of episodes (same seeds and noise)")
    ap.add_argument("--relay", type=float, default=0.0, help="... and with corners laid short, let go and grasped again in this share (FoldOperator's relay)")
    ap.add_argument("--mask", action="store_true", help="never fit the TDNN to the demonstrated mistakes, only to the recoveries (with --retry/--relay)")
    ap.add_argument("--noise", type=float, default=0.15, help="the operator's action noise (with --retry)")
    ap.add_argument("--episodes", type=int, default=70, help="demonstrations (with --retry)")
    ap.add_argument("--test-seed", type=int, default=50_000)
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--label", default=None)
    ap.add_argument("--full-fit", action="store_true", help="fit the DCAE too (seed and settings of the config), instead of keeping the base's")
    ap.add_argument("--data-dir", default="runs/teleop_table3")
    ap.add_argument("--out", default=str(HERE / "teleop_selection.jsonl"))
    args = ap.parse_args()
    if args.test_seed >= 60_000:
        raise SystemExit("teleop_select chooses on the selection seeds; the test seeds 60000+ are teleop_table3.py's")
    import dataclasses

    import numpy as np
    import torch

    from stagegym.config_flags import parse_set
    from stagegym.data import load
    from stagegym.wrappers.teleop import TeleopConfig, TeleopModel

    torch.set_num_threads(1)
    base = TeleopModel.load(args.base)
    pairs = parse_set(TeleopConfig, args.set)
    if args.seed is not None:
        pairs["seed"] = args.seed
    config = dataclasses.replace(base.config, **pairs)
    config.validate()
    sets = sorted(args.set) + ([f"seed={args.seed}"] if args.seed is not None else []) + ([f"retry={args.retry:g}"] if args.retry > 0 else [])
    sets += ([f"relay={args.relay:g}"] if args.relay > 0 else []) + (["mask"] if args.mask else []) + (["full-fit"] if args.full_fit else [])
    demos = Path(args.demos)
    row_weights = None
    if args.retry > 0 or args.relay > 0:
        from stagegym.data.collect import collect
        from stagegym.envs.nextage.cloth_fold import FoldOperator

        relay = f"_relay{args.relay:g}" if args.relay > 0 else ""
        demos = Path(args.data_dir) / f"demos{args.episodes}_s1000_n{args.noise:g}{f'_retry{args.retry:g}' if args.retry > 0 else ''}{relay}.h5"
        spans_path = demos.with_suffix(".spans.json")  # each written episode's demonstrated mistake (FoldOperator.mistake_span)
        if not demos.exists() or len(load(demos)) != args.episodes or ((relay or args.mask) and not spans_path.exists()):
            operators, spans = [], {}

            def driver(env):
                operators.append(FoldOperator(env, noise=args.noise, retry=args.retry, relay=args.relay))
                return operators[-1]

            def on_episode(position, ep):
                spans[position] = operators[-1].mistake_span

            t0 = time.perf_counter()
            stats = collect("stagegym/ClothFold-v0", args.episodes, 0, demos, seed=1000, noise=args.noise, progress=False, env_kwargs={"cloth": "trained"},
                            overwrite=True, driver=driver, on_episode=on_episode)  # fmt: skip
            spans_path.write_text(json.dumps({str(k): v for k, v in spans.items()}))
            print(f"recorded {demos} in {time.perf_counter() - t0:.0f} s ({stats.expert_failures} failed episodes redone; "
                  f"{sum(v is not None for v in spans.values())} with a recovery)", flush=True)  # fmt: skip
        if args.mask:
            # a window whose first predicted row follows a mistake's action is never a target (DART-like: the
            # mistake's states are inputs, the recovery from them the targets)
            spans = json.loads(spans_path.read_text())
            weights = []
            for i, ep in enumerate(load(demos).expert()):
                w = np.ones(ep.num_frames, np.float32)
                span = spans.get(str(i))
                if span is not None:
                    w[span[0] + 1 : span[1] + 1] = 0.0  # row r is the observation after action r - 1
                weights.append(w)
            row_weights = np.concatenate(weights)
            print(f"masked {int((row_weights == 0).sum())} of {len(row_weights)} rows as demonstrated mistakes", flush=True)
    stem = f"teleop_{args.tag}" + "".join("_" + p.replace("=", "-") for p in sets)
    path = Path(args.data_dir) / f"{stem}.zip"
    label = args.label or (f"{args.episodes} demos, noise {args.noise:g}, " + ", ".join(sets) + ("" if args.full_fit else " (TDNN refitted on the chosen model's DCAE)"))
    fit_json = path.with_suffix(".fit.json")
    decoding = {"binary_grip"}  # settings of online generation only: the base's networks are kept, nothing is fitted
    if pairs and set(pairs) <= decoding and not (args.retry or args.relay or args.mask) and args.demos == ap.get_default("demos"):
        model = TeleopModel.load(args.base)
        model.config = config
        fit = {"decoding_of": str(args.base)}
        label = args.label or (f"{args.episodes} demos, noise {args.noise:g}, " + ", ".join(sets) + " (the chosen model's networks, not refitted)")
        if not path.exists():
            model.save(path)
    elif path.exists():
        model = TeleopModel.load(path)
        fit = json.loads(fit_json.read_text()) if fit_json.exists() else {}
    else:
        t0 = time.perf_counter()
        model = TeleopModel(config).fit(load(demos), dcae_from=None if args.full_fit else base, row_weights=row_weights)
        seconds = time.perf_counter() - t0
        model.save(path)
        # fit_seconds, dcae_loss, tdnn_loss: what teleop_table3.py's report reads; the DCAE is the base's (not refitted,
        # and a loaded model keeps no training losses: its loss is NaN here)
        dcae_loss = model.losses["dcae"][-1] if model.losses["dcae"] else float("nan")
        fit = {"fit_seconds": seconds, "dcae_loss": dcae_loss, "tdnn_loss": model.losses["tdnn"][-1]}
        if not args.full_fit:
            fit.update(tdnn_fit_seconds=seconds, dcae_from=str(args.base))
        fit_json.write_text(json.dumps(fit))
        print(f"fitted {path} in {seconds:.0f} s, final TDNN loss {fit['tdnn_loss']:.4f}", flush=True)
    score = judge_on_selection(model, label, path, Path(args.out), args.test_seed, args.trials, fit)
    print(f"{label}: grabbed+folded trained {score['trained']}/{3 * args.trials}, untrained {score['untrained']}/{3 * args.trials}", flush=True)


def judge_on_selection(model, label: str, model_path: Path, out: Path, test_seed: int, trials: int, extra: dict | None = None) -> dict[str, int]:
    """Online generation alone on the selection seeds, ``trials`` per cloth type, each trial appended to ``out``
    with the variant ``label`` (those already there are kept, not rerun); grabbed + folded per cell."""
    rows = []
    if out.exists():
        for line in out.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by a kill
                continue
    done = {(r["variant"], r["cloth"], r["seed"]) for r in rows}
    for types in (UNTRAINED, TRAINED):
        for ti, cloth in enumerate(types):
            for k in range(trials):
                seed = test_seed + 100 * ti + k
                if (label, cloth, seed) in done:
                    continue
                rec = run_trial(model, cloth, seed)
                rec.update(cloth=cloth, seed=seed, variant=label, model=str(model_path), **(extra or {}))
                append(out, rec)
                rows.append(rec)
                print(f"{cloth}/{seed}: grabbed={rec['grabbed']} folded={rec['folded']} steps={rec['steps']}", flush=True)
    score = {"trained": 0, "untrained": 0}
    for r in rows:
        if r["variant"] == label:
            score["trained" if r["cloth"] in TRAINED else "untrained"] += int(r["grabbed"] and r["folded"])
    return score


if __name__ == "__main__":
    main()
