#!/usr/bin/env python
"""Held-out quality of every stage-terminal feature x classifier cell on the three ABB tasks.

For each task: fit on a training dataset (20 expert + 10 negative episodes, seeds from 0), evaluate
on a held-out one (12 expert + 12 negatives, seeds from 1000, refused if they overlap) plus a ladder
of noisier experts (noise 0.3 and 1.0, 3 episodes each, recorded once per task and shared by every
cell), with :func:`stagegym.wrappers.quality.evaluate`: live stage accuracy, VOC, worst-kind AUROC of
the returns, whether every expert episode out-earns every failure, Kendall tau over the ladder and
EPIC to the simulator's potential. The reward is the default (potential form, gamma 0.99); the
``--proprio`` cells add the arm's own state to the image features (``proprio=True``). ``--set KEY=VALUE``
(repeatable) changes a :class:`StageTerminalConfig` field for every cell of the run, and ``--label`` names
those cells: they are new rows beside the plain ones (``--set hmm_advance=0.2 --label "stage HMM 0.2"``:
the stage-order filter). Choose such settings on held-out seeds other than these (``--data-dir`` holds them).

Datasets are made with `stagegym demos collect` if missing; each finished cell is appended to the
JSONL at once, so a killed run resumes where it stopped. Writes ``reward_quality.jsonl`` and the
markdown table ``reward_quality.md`` next to this script.

Run: ``.venv/bin/python benchmarks/reward_quality.py [--data-dir /tmp/q] [--features hog,depth,cnn,tcn] [--set KEY=VALUE --label NAME]``
(tens of minutes on 2 cores: the CNN and TCN cells dominate).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ENVS = ("PushBall", "Tetris", "KitAssembly")


def _dataset(env: str, split: str, data_dir: Path) -> Path:
    from stagegym.data import collect, read_seed_ranges

    path = data_dir / f"{env}_{split}.h5"
    if not path.exists():
        if split == "train":
            collect(f"stagegym/{env}-v0", 20, 10, path, seed=0, progress=True)
        else:
            train = _dataset(env, "train", data_dir)
            collect(f"stagegym/{env}-v0", 12, 12, path, seed=1000, exclude_seeds=read_seed_ranges(train), progress=True)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-dir", type=Path, default=Path("runs/reward_quality_data"))
    ap.add_argument("--envs", default=",".join(ENVS))
    ap.add_argument("--features", default="hog,depth,cnn,tcn")
    ap.add_argument("--classifiers", default="knn,svm,rf", help="classifiers of the plain cells ('' for none: only the --proprio cells)")
    ap.add_argument("--proprio", default="hog:rf,hog:svm", help="feature:classifier cells also fitted with proprio=True ('' for none)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a StageTerminalConfig field for every cell of this run (JSON value, else a string); repeatable, needs --label")
    ap.add_argument("--label", default="", help="names the cells of this run's --set options (their rows are kept apart from the plain ones)")
    ap.add_argument("--out", type=Path, default=HERE / "reward_quality.jsonl")
    args = ap.parse_args()
    options = parse_overrides(args.overrides)
    if options and not args.label:
        ap.error("--set needs --label: the table must say which rows carry the changed settings")
    if options.get("proprio_head") and any(args.classifiers.split(",")):
        ap.error("--set proprio_head=true applies to the --proprio cells only: add --classifiers ''")

    import torch

    from stagegym.data import load
    from stagegym.wrappers.quality import evaluate, noisy_expert_episodes
    from stagegym.wrappers.stage_terminal import StageTerminalConfig, StageTerminalModel

    torch.set_num_threads(1)
    args.data_dir.mkdir(parents=True, exist_ok=True)
    done = set()
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            try:
                r = json.loads(line)
                done.add((r["env"], r["feature"], r["classifier"], bool(r.get("proprio", False)), r.get("label", "")))
            except (json.JSONDecodeError, KeyError):
                continue
    for env in args.envs.split(","):
        train = load(_dataset(env, "train", args.data_dir))
        held = load(_dataset(env, "heldout", args.data_dir))
        ladder = None
        cells = [(f, c, False) for f in args.features.split(",") for c in args.classifiers.split(",") if c]
        cells += [(*cell.split(":"), True) for cell in args.proprio.split(",") if cell]
        for feat, clf, proprio in cells:
                if (env, feat, clf, proprio, args.label) in done:
                    continue
                if ladder is None:
                    ladder = noisy_expert_episodes(held, (0.3, 1.0), 3, avoid=train.seed_ranges)
                t0 = time.perf_counter()
                model = StageTerminalModel(StageTerminalConfig(feature=feat, classifier=clf, proprio=proprio, **options)).fit(train)
                t1 = time.perf_counter()
                rep = evaluate(model, held, extra=ladder, train_seeds=model.train_seeds)
                row = {"env": env, "feature": feat, "classifier": clf, "proprio": proprio, **({"label": args.label, "options": options} if args.label else {}), "fit_s": t1 - t0, "eval_s": time.perf_counter() - t1, **rep.summary()}
                with args.out.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                print(f"{env:12s} {feat:5s} {clf:3s} {'+state' if proprio else '      '} {args.label} acc {rep.stage_accuracy:.3f} VOC {rep.voc:.3f} AUROC {rep.auroc_min:.3f} "
                      f"above {rep.expert_above_all} tau {rep.kendall:.3f} EPIC {rep.epic:.3f} ({t1 - t0:.0f}+{time.perf_counter() - t1:.0f} s)", flush=True)  # fmt: skip
    write_markdown(args.out, args.out.with_suffix(".md"))


def parse_overrides(pairs: list[str]) -> dict:
    """``--set KEY=VALUE`` pairs as StageTerminalConfig fields (:func:`stagegym.config_flags.parse_set`); the
    cells' own fields are refused."""
    from dataclasses import dataclass

    from stagegym.config_flags import parse_set
    from stagegym.wrappers.stage_terminal import StageTerminalConfig

    @dataclass
    class _CellOptions(StageTerminalConfig):
        """Options checked as a --proprio cell would use them (proprio_head needs proprio, which the cell sets)."""

        def __post_init__(self) -> None:
            self.proprio = self.proprio or self.proprio_head is True
            super().__post_init__()

    _CellOptions.__name__ = _CellOptions.__qualname__ = "StageTerminalConfig"  # messages name the config the user knows
    try:
        return parse_set(_CellOptions, pairs, fixed=("feature", "classifier", "proprio"), fixed_why="feature, classifier and proprio are the cells")
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc


def write_markdown(jsonl: Path, out: Path) -> None:
    rows = [json.loads(line) for line in jsonl.read_text().splitlines() if line.strip()]
    feats = ["hog", "depth", "cnn", "tcn"]
    rows.sort(key=lambda r: (ENVS.index(r["env"]) if r["env"] in ENVS else 99, r.get("label", ""), bool(r.get("proprio")),
                             feats.index(r["feature"]) if r["feature"] in feats else 99))  # fmt: skip

    def f(x, pct=False):
        if x is None or (isinstance(x, float) and np.isnan(x)):
            return "n/a"
        return f"{100 * x:.1f}" if pct else f"{x:.2f}"

    lines = [
        "Stage-terminal reward (potential form, gamma 0.99), fitted on 30 demos (seeds 0-~40), judged on held-out seeds "
        "(1000+): 12 expert, 12 negatives, and 6 experts with action noise 0.3 / 1.0 (their frames count in the stage "
        "accuracy too). CNN cells: Push a Ball, and Tetris KNN only (each costs ~10 min on 2 cores). Rows with a "
        "label after the feature were fitted with the labelled settings (`--set`, in the JSONL's `options`); "
        "\"stage HMM a\" is the stage-order filter `hmm_advance=a`, chosen per task on other held-out seeds (5000+).",
        "",
        "| task | feature | classifier | stage acc. [%] | VOC | AUROC (worst kind) | expert above all | Kendall tau | EPIC |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        above = {True: "yes", False: "no", None: "n/a"}[r["expert_above_all"]]
        lines.append(
            f"| {r['env']} | {r['feature']}{' + arm state' if r.get('proprio') else ''}{', ' + r['label'] if r.get('label') else ''} | {r['classifier']} | {f(r['stage_accuracy'], True)} | {f(r['voc'])} | "
            f"{f(r['auroc_min'])} | {above} | {f(r['kendall'])} | {f(r['epic'])} |"
        )
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
