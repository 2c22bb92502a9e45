"""BODA's judgement quality on held-out seeds (the issue's evaluation of the paper's Sec. III-C and Fig. 11).

For each task and demonstration budget: fit BODA on ``demos`` expert demonstrations plus the experts'
mistake modes and random episodes (training seeds from 0), judge every stage-end query of a held-out set
(seeds from 100000, refused if they overlap) with ``boda``, ``boda-A`` and ``boda-B``, and write
``judgement.md`` (the whole table), ``judgement.jsonl`` (rows) and ``judgement_<demos>.png`` (F1 bars).

Run: ``python benchmarks/boda/judgement.py [--tasks Tetris,PushBall,KitAssembly] [--demos 10,20,50] [--size 64] [--grip]``.
Data and models are cached under ``--cache`` (default ``runs/boda/``; a second run reuses them). ``--size`` other
than 64 records both sets at that image size and writes ``judgement_s<size>.*`` (its data and models cached
apart); ``--grip`` fits the change module with the gripper's state terms (``BODAConfig.grip``) and writes
``judgement_grip.*`` (models cached apart, the same data).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

import stagegym  # noqa: F401
from stagegym.data import collect, load, read_seed_ranges
from stagegym.wrappers.boda import BODAConfig, BODAReward
from stagegym.wrappers.boda.evaluate import judgement_rows, markdown_table, plot_f1

HERE = Path(__file__).resolve().parent
CACHE = Path("runs/boda")
#: episode caps: negatives run to them (experts finish well before: 45-100 steps)
CAPS = {"Tetris": 120, "PushBall": 120, "KitAssembly": 170}
NEGATIVES, HELDOUT, HELDOUT_NEGATIVES = 24, 20, 30


def suffix(size: int) -> str:
    """The name suffix of data, models and outputs at an image size other than the default 64."""
    return "" if size == 64 else f"_s{size}"


def data(task: str, demos_max: int, size: int = 64, cache: Path = CACHE) -> tuple[Path, Path]:
    """Training set (``demos_max`` experts + negatives, seeds from 0) and held-out set (seeds from 100000),
    ``size`` x ``size`` frames."""
    cache.mkdir(parents=True, exist_ok=True)
    train = cache / f"{task}_train_{demos_max}{suffix(size)}.h5"
    heldout = cache / f"{task}_heldout{suffix(size)}.h5"
    env = f"stagegym/{task}-v0"
    if not train.exists():
        collect(env, demos_max, NEGATIVES, train, seed=0, width=size, height=size, max_steps=CAPS[task], progress=False)
    if not heldout.exists():
        collect(env, HELDOUT, HELDOUT_NEGATIVES, heldout, seed=100_000, width=size, height=size, max_steps=CAPS[task],
                progress=False, exclude_seeds=read_seed_ranges(train))  # fmt: skip
    return train, heldout


def variant_tag(config: BODAConfig) -> str:
    """The name suffix of a model fitted with the state options (``_grip``, ``_proprio``, both) and with per-stage
    thresholds (``_st``)."""
    return ("_grip" if config.grip else "") + ("_proprio" if config.proprio else "") + ("_st" if config.stage_thresholds else "")


def fitted(task: str, train: Path, demos: int, config: BODAConfig, cache: Path = CACHE) -> tuple[BODAReward, float]:
    """BODA on the first ``demos`` experts of ``train`` and all its negatives (cached model file, named by the
    training set too: the same budget taken from another set has other negatives)."""
    path = cache / f"boda-{train.stem}-{demos}{variant_tag(config)}.zip"
    if path.exists():
        return BODAReward.load(path), float("nan")
    ds = load(train)
    experts = [i for i, ep in enumerate(ds.episodes) if ep.kind == "expert"][:demos]
    others = [i for i, ep in enumerate(ds.episodes) if ep.kind != "expert"]
    t0 = time.perf_counter()
    model = BODAReward(config).fit(ds.select(experts + others))
    seconds = time.perf_counter() - t0
    model.save(path)
    return model, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="Tetris,PushBall,KitAssembly")
    parser.add_argument("--demos", default="10,20,50")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--size", type=int, default=64, help="image size of both sets (default 64, the envs' default)")
    parser.add_argument("--grip", action="store_true", help="the change module also reads the gripper's state terms (BODAConfig.grip)")
    parser.add_argument("--proprio", action="store_true", help="the stage classifiers also read the arm's own state terms (BODAConfig.proprio)")
    parser.add_argument("--stage-thresholds", action="store_true", help="the change module's threshold per stage (BODAConfig.stage_thresholds)")
    parser.add_argument("--cache", type=Path, default=CACHE, help="where data and models are kept (default runs/boda)")
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    budgets = [int(d) for d in args.demos.split(",")]
    rows, fits = [], []
    for task in args.tasks.split(","):
        train, heldout = data(task, max(budgets), args.size, args.cache)
        held = load(heldout)
        for demos in budgets:
            model, seconds = fitted(task, train, demos, BODAConfig(grip=args.grip, proprio=args.proprio, stage_thresholds=args.stage_thresholds), args.cache)
            overlap = {tuple(r) for r in model.train_seeds or []} & {tuple(r) for r in held.seed_ranges}
            if overlap:
                raise SystemExit(f"held-out seeds overlap the training seeds {overlap}")
            q = model.queries(held)
            rows += judgement_rows(model, q, task=task, demos=demos)
            fits.append({"task": task, "demos": demos, "fit_seconds": seconds, **{f"{k}_seconds": v for k, v in model.fit_seconds.items()}})
            print(task, demos, f"fit {seconds:.0f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    tag = suffix(args.size) + variant_tag(BODAConfig(grip=args.grip, proprio=args.proprio, stage_thresholds=args.stage_thresholds))
    with (args.out / f"judgement{tag}.jsonl").open("w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    for demos in budgets:
        plot_f1(rows, args.out / f"judgement{tag}_{demos}.png", demos)
    fit_lines = [f"| {f['task']} | {f['demos']} | {f['fit_seconds']:.0f} |" for f in fits]
    md = [
        "# BODA judgement quality on held-out seeds",
        "",
        f"Reproduce: `python benchmarks/boda/judgement.py --tasks {args.tasks} --demos {args.demos}"
        + ("" if args.size == 64 else f" --size {args.size}") + (" --grip" if args.grip else "") + (" --proprio" if args.proprio else "")
        + (" --stage-thresholds" if args.stage_thresholds else "")
        + ("" if args.cache == Path("runs/boda") else f" --cache {args.cache}")
        + f"` ({args.threads} torch threads; {args.size}x{args.size} frames"
        + ("; the change module also reads the gripper's state terms" if args.grip else "")
        + ("; the stage classifiers also read the arm's state" if args.proprio else "")
        + ("; the change module's threshold per stage" if args.stage_thresholds else "") + ").",
        f"Training: N expert demonstrations + {NEGATIVES} negatives (the experts' mistake modes and random actions, in turn), seeds from 0;",
        f"held-out: {HELDOUT} experts + {HELDOUT_NEGATIVES} negatives from seed 100000. Truth: the simulator's `stages_done` at the queried frame.",
        "Groups: `overall` (every query), per stage, and `hard: <mode>` (the mode's queries with the expert queries of the same stages).",
        "Goal: F1 >= 95 % overall and on each hard case for `boda`; ✗ marks F1 below it.",
        "",
        markdown_table(rows),
        "",
        "Fit time (s, whole model: classifiers + both Siamese modules; NaN: loaded from the cache):",
        "",
        "| task | demos | fit s |",
        "|---|---|---|",
        *fit_lines,
        "",
    ]
    (args.out / f"judgement{tag}.md").write_text("\n".join(md))
    print(markdown_table([r for r in rows if r["group"] == "overall" or r["group"].startswith("hard")]))


if __name__ == "__main__":
    main()
