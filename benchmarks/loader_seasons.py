#!/usr/bin/env python
"""Season transfer of visual stage and terminal classifiers on Pile Loading: the pile-loading paper's Tables 1-3
and Figure 8, in simulation.

Datasets (64x64 egocentric left-camera images with depth, `stagegym demos collect` with ``season=``): summer
training (24 expert + 12 negative episodes: the ``short`` and ``dump`` mistakes and random actions), and held-out
summer, autumn and winter sets (12 expert + 6 negatives each), every set on its own seed range.

* **Table 1** (paper Scenario 1): every feature x classifier fitted on summer, stage accuracy per frame on the
  held-out summer, autumn and winter sets; two stages (approach vs. fill+lift merged, as the paper) and three.
  The paper uses 2-fold CV within summer for its summer column; here the summer column is a held-out summer set.
* **Table 2** (Scenario 2): fitted and tested on a mix of all seasons (the three held-out sets and summer
  training pooled, 2-fold cross-validation split by episode, repeated twice: the paper repeats 5 times), two
  and three stages.
* **Table 3**: terminal-state accuracy (balanced: the terminal frame is rare) of the same classifiers, trained on
  summer and tested on each season, and on the mix.
* **Figure 8**: cumulative learned reward (the potential-based form of the stage-terminal wrapper and the paper's
  cumulative form) over summer and winter expert episodes, for the summer-trained best cell.

As in the paper, the time-contrastive feature is trained on summer only (and so is every feature's z-score
selection, which the classifiers refit), and only images are used (no proprioception). Features are computed
once per frame and feature and shared by the classifiers. Finished cells are appended to the JSONL at once,
so an interrupted run resumes. Writes ``loader_seasons.jsonl``, ``loader_seasons.md``, ``loader_seasons.png``
and ``loader_cumulative.png`` next to this script.

Run: ``.venv/bin/python benchmarks/loader_seasons.py [--data-dir runs/loader_seasons] [--features hog,depth,cnn,tcn]``
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ENV_ID = "stagegym/PileLoading-v0"
#: name -> (season, expert episodes, negatives, first seed)
SETS = {
    "summer_train": ("summer", 24, 12, 0),
    "summer": ("summer", 12, 6, 1000),
    "autumn": ("autumn", 12, 6, 2000),
    "winter": ("winter", 12, 6, 3000),
}
TESTS = ("summer", "autumn", "winter")
CV_REPEATS = 2  #: the paper repeats its 2-fold CV 5 times; twice keeps the 12 cells within an hour on 2 cores
MAX_STEPS = 200  # a failed scoop is over well before; keeps random episodes from dominating the frames


def dataset(name: str, data_dir: Path):
    from stagegym.data import collect, load

    season, n, neg, seed = SETS[name]
    path = data_dir / f"{name}.h5"
    if not path.exists():
        collect(ENV_ID, n, neg, path, seed=seed, env_kwargs={"season": season}, max_steps=MAX_STEPS, progress=True)
    return load(path)


def merge_stages(ds):
    """The same episodes labelled with two stages: approach, and fill + lift merged (the paper's Table 1)."""
    from stagegym.data import Dataset

    meta = replace(ds.meta, stage_names=("approach", "load"))
    episodes = []
    for ep in ds.episodes:
        stage = np.asarray(ep.stage)
        merged = np.where(stage >= 3, 2, np.minimum(stage, 1))
        done = np.asarray(ep.stages_done)
        completed = np.asarray(ep.stage_completed)
        # the end of fill is inside the merged stage now; the end of lift ends it
        completed = np.select([completed == 0, completed == 2], [0, 1], -1)
        episodes.append(replace(ep, stage=merged, stages_done=np.stack([done[:, 0], done[:, 2]], axis=1), stage_completed=completed))
    return Dataset(meta, episodes)


def pooled(parts):
    from stagegym.data import Dataset

    episodes = [ep for d in parts for ep in d.episodes]
    return Dataset(parts[0].meta, [replace(ep, id=i) for i, ep in enumerate(episodes)])


def features_of(feature: str, sets: dict, train) -> dict[str, np.ndarray]:
    """Every frame's feature in every set; a trainable feature is fitted on the summer training frames."""
    from stagegym.wrappers.features import make_feature

    feat = make_feature(feature)
    keys = tuple(sorted(set(feat.inputs)))
    if feat.trainable:
        fr = train.frames(keys=keys)
        feat.fit(fr.obs, fr.stage_class(train.num_stages), fr.episode)
    out = {}
    for name, ds in sets.items():
        fr = ds.frames(keys=keys)
        out[name] = feat.transform_sequence(fr.obs, fr.episode)
    return out


def stage_and_terminal_acc(model, ds, feats: np.ndarray, stages: int) -> tuple[float, float]:
    from sklearn.metrics import balanced_accuracy_score

    fr = ds.frames(keys=model.obs_keys)
    pred = model.predict_frames(fr.obs, fr.episode, feats)
    acc = float((pred["p_stage"].argmax(1) == fr.stage_class(stages)).mean())
    term = fr.terminal
    bacc = float(balanced_accuracy_score(term, pred["p_terminal"] >= 0.5))
    return acc, bacc


def fit(feature: str, clf: str, ds, feats: np.ndarray, trainable: bool, progress: bool = False):
    from stagegym.wrappers.stage_terminal import StageTerminalConfig, StageTerminalModel

    # the tables read the stage and terminal classifiers only: no within-stage progress regressor to fit
    model = StageTerminalModel(StageTerminalConfig(feature=feature, classifier=clf, seed=0, progress_head=progress))
    return model.fit(ds, base_features=feats, feature_fitted=trainable)


def mixed_cv(feature: str, clf: str, mix, feats: np.ndarray, trainable: bool) -> dict[str, float]:
    """2-fold CV x CV_REPEATS on the pooled seasons (the features fixed: the paper trains its TCR on summer only)."""
    from stagegym.wrappers.stage_terminal import StageTerminalConfig, cross_validate

    out = {}
    for label, ds in (("3", mix), ("2", merge_stages(mix))):
        cfg = StageTerminalConfig(feature=feature, classifier=clf, seed=0, progress_head=False)
        # a trainable feature's summer-trained output is passed as fixed features (fold_features keeps them as is)
        fold = [feats] * (2 * CV_REPEATS) if trainable else None
        rep = cross_validate(ds, cfg, repeats=CV_REPEATS, base_features=None if trainable else feats, fold_features=fold, traces=0)
        out[f"mix_stage{label}"] = rep.mean("stage_acc")
        if label == "3":
            out["mix_terminal_bacc"] = rep.mean("terminal_bacc")
    return out


def write_tables(rows: list[dict], path: Path) -> None:
    label = {"hog": "HOG", "cnn": "CNN (EffNet-Lite0)", "tcn": "TCN", "depth": "Depth"}

    def pct(x) -> str:
        return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.0f}"

    lines = [
        "# Pile Loading: season transfer of visual stage and terminal classifiers",
        "",
        "Reproduce: `.venv/bin/python benchmarks/loader_seasons.py`. Frame accuracy [%] on held-out seeds, 64x64 egocentric",
        "left-camera images (depth: its depth image), no smoothing. Summer training: 24 expert + 12 negative episodes; each",
        "test season 12 expert + 6 negatives. Chance for two stages ~50-60 %, for three ~40 %.",
        "",
        "## Table 1: trained on summer, two stages (approach | fill+lift) and three",
        "",
        "| Feature | Classifier | summer (2) | autumn (2) | winter (2) | summer (3) | autumn (3) | winter (3) |",
        "|---|---|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {label.get(r['feature'], r['feature'])} | {r['classifier'].upper()} | "
            + " | ".join(pct(r.get(f"{s}_stage2")) for s in TESTS) + " | "
            + " | ".join(pct(r.get(f"{s}_stage3")) for s in TESTS) + " |"
        )
    lines += [
        "",
        f"## Table 2: trained and tested on all seasons mixed (2-fold CV x {CV_REPEATS}, split by episode)",
        "",
        "| Feature | Classifier | two stages | three stages |",
        "|---|---|--:|--:|",
    ]
    for r in rows:
        lines.append(f"| {label.get(r['feature'], r['feature'])} | {r['classifier'].upper()} | {pct(r.get('mix_stage2'))} | {pct(r.get('mix_stage3'))} |")
    lines += [
        "",
        "## Table 3: terminal-state balanced accuracy, trained on summer / on the mix",
        "",
        "| Feature | Classifier | summer | autumn | winter | mix (CV) |",
        "|---|---|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {label.get(r['feature'], r['feature'])} | {r['classifier'].upper()} | "
            + " | ".join(pct(r.get(f"{s}_terminal_bacc")) for s in TESTS) + f" | {pct(r.get('mix_terminal_bacc'))} |"
        )
    path.write_text("\n".join(lines) + "\n")


def plot_transfer(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [f"{r['feature']}+{r['classifier']}" for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(max(6, 0.55 * len(rows) + 2), 3.6))
    for k, (s, colour) in enumerate(zip(TESTS, ("#d9a441", "#7a4a2a", "#7fa7d9"))):
        ax.bar(x + (k - 1) * 0.27, [100 * r.get(f"{s}_stage2", np.nan) for r in rows], 0.27, label=f"tested on {s}", color=colour)
    ax.axhline(85, color="k", lw=0.8, ls="--", label="goal 85 % (winter)")
    ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("stage accuracy [%] (two stages)")
    ax.set_ylim(0, 100)
    ax.set_title("Pile Loading: classifiers trained on summer, tested on each season")
    ax.legend(fontsize=7, ncol=4, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_cumulative(model, sets: dict, feats: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=False)
    for ax, season in zip(axes, ("summer", "winter")):
        ds = sets[season]
        bounds = np.cumsum([0] + [ep.num_frames for ep in ds.episodes])
        fr = ds.frames(keys=model.obs_keys)
        pred = model.predict_frames(fr.obs, fr.episode, feats[season])
        shown = 0
        for i, ep in enumerate(ds.episodes):
            if not ep.is_expert or shown >= 4:
                continue
            sl = slice(bounds[i], bounds[i + 1])
            out = model.rewards_from_probabilities(pred["p_stage"][sl], pred["p_terminal"][sl], pred["features"][sl], reward="cumulative")
            ax.plot(np.cumsum(out.reward), lw=1.2, label=f"seed {ep.seed}")
            shown += 1
        ax.set_title(f"{season}: expert episodes")
        ax.set_xlabel("step (0.1 s)")
        ax.set_ylabel("cumulative reward (stage + terminal)")
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-dir", type=Path, default=Path("runs/loader_seasons"))
    ap.add_argument("--features", default="hog,depth,cnn,tcn")
    ap.add_argument("--classifiers", default="knn,svm,rf")
    ap.add_argument("--out", type=Path, default=HERE / "loader_seasons.jsonl")
    args = ap.parse_args()

    import torch

    from stagegym.wrappers.features import make_feature

    torch.set_num_threads(1)
    args.data_dir.mkdir(parents=True, exist_ok=True)
    sets = {name: dataset(name, args.data_dir) for name in SETS}
    two = {name: merge_stages(ds) for name, ds in sets.items()}
    mix = pooled([sets[n] for n in SETS])
    rows: list[dict] = []
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    done = {(r["feature"], r["classifier"]) for r in rows}
    for feature in args.features.split(","):
        todo = [c for c in args.classifiers.split(",") if (feature, c) not in done]
        if not todo:
            continue
        t0 = time.perf_counter()
        feats = features_of(feature, sets, sets["summer_train"])
        feats["mix"] = np.concatenate([feats[n] for n in SETS])
        trainable = make_feature(feature).trainable
        print(f"{feature}: features of {sum(len(f) for n, f in feats.items() if n != 'mix')} frames in {time.perf_counter() - t0:.0f} s", flush=True)
        for clf in todo:
            t1 = time.perf_counter()
            row: dict = {"feature": feature, "classifier": clf}
            for stages, data in ((3, sets), (2, two)):
                model = fit(feature, clf, data["summer_train"], feats["summer_train"], trainable)
                for s in TESTS:
                    acc, bacc = stage_and_terminal_acc(model, data[s], feats[s], stages)
                    row[f"{s}_stage{stages}"] = acc
                    if stages == 3:
                        row[f"{s}_terminal_bacc"] = bacc
            row.update(mixed_cv(feature, clf, mix, feats["mix"], trainable))
            row["seconds"] = round(time.perf_counter() - t1, 1)
            rows.append(row)
            with args.out.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)
    order = {f: i for i, f in enumerate(("hog", "depth", "cnn", "tcn"))}
    rows.sort(key=lambda r: (order.get(r["feature"], 9), r["classifier"]))
    write_tables(rows, HERE / "loader_seasons.md")
    plot_transfer(rows, HERE / "loader_seasons.png")
    best = max(rows, key=lambda r: r.get("winter_stage3", 0.0))
    feats = features_of(best["feature"], sets, sets["summer_train"])
    model = fit(best["feature"], best["classifier"], sets["summer_train"], feats["summer_train"], make_feature(best["feature"]).trainable, progress=True)
    plot_cumulative(model, sets, feats, HERE / "loader_cumulative.png", f"{best['feature']} + {best['classifier']} trained on summer (three stages)")
    quality_section(model, sets, best, HERE / "loader_seasons.md")
    print((HERE / "loader_seasons.md").read_text())


def quality_section(model, sets: dict, best: dict, path: Path) -> None:
    """The held-out reward metrics (stagegym.wrappers.quality) of the best summer-trained cell on each season."""
    from stagegym.wrappers.quality import evaluate

    lines = [
        "",
        f"## Held-out reward quality of the best summer-trained cell ({best['feature']} + {best['classifier']}, three stages)",
        "",
        "The reward as an agent gets it (potential form, gamma 0.99, smoothed, stage order kept) on each held-out season:",
        "live stage accuracy, VOC (expert progress vs time), the worst AUROC of episode returns (expert vs each mistake and",
        "random), whether every expert episode out-earns every failure, EPIC distance to the simulator's potential.",
        "",
        "| tested on | stage acc. | VOC | AUROC (worst) | expert above all | EPIC |",
        "|---|--:|--:|--:|---|--:|",
    ]
    for s in TESTS:
        q = evaluate(model, sets[s], train_seeds=sets["summer_train"].seed_ranges).summary()
        lines.append(
            f"| {s} | {100 * q['stage_accuracy']:.0f} % | {q['voc']:.2f} | {q['auroc_min']:.2f} | "
            f"{'yes' if q['expert_above_all'] else 'no'} | {q['epic']:.2f} |"
        )
    with path.open("a") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
