"""Offline evaluation of stage-terminal models on recorded episodes: the paper's repeated k-fold
cross-validation split by episode, its Table 2 layout, and trace plots."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from stagegym.wrappers.features import make_feature
from stagegym.wrappers.stage_terminal.config import CLASSIFIERS, StageTerminalConfig
from stagegym.wrappers.stage_terminal.model import StageTerminalModel, rows_of

@dataclass
class FoldResult:
    """Metrics of one train/test split (accuracies in [0, 1])."""

    stage_acc: float
    stage_acc_smoothed: float
    stage_acc_monotone: float
    stage_acc_train: float
    terminal_acc: float
    terminal_bacc: float
    episode_success_acc: float
    stage_confusion: np.ndarray
    terminal_confusion: np.ndarray
    fit_seconds: float


@dataclass
class EvalReport:
    """Cross-validated results (the paper's protocol: 2-fold CV repeated 5 times, split by episode)."""

    config: StageTerminalConfig
    folds: list[FoldResult]
    stage_names: tuple[str, ...]
    traces: list[dict[str, Any]] = field(default_factory=list)

    def mean(self, metric: str) -> float:
        return float(np.mean([getattr(f, metric) for f in self.folds]))

    def std(self, metric: str) -> float:
        return float(np.std([getattr(f, metric) for f in self.folds]))

    @property
    def stage_confusion(self) -> np.ndarray:
        return np.sum([f.stage_confusion for f in self.folds], axis=0)

    @property
    def terminal_confusion(self) -> np.ndarray:
        return np.sum([f.terminal_confusion for f in self.folds], axis=0)

    METRICS = ("stage_acc", "stage_acc_smoothed", "stage_acc_monotone", "stage_acc_train", "terminal_acc", "terminal_bacc", "episode_success_acc")

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {m: {"mean": self.mean(m), "std": self.std(m)} for m in self.METRICS}
        out["folds"] = len(self.folds)
        out["stage_confusion"] = self.stage_confusion.tolist()
        out["terminal_confusion"] = self.terminal_confusion.tolist()
        return out


def episode_folds(dataset, folds: int = 2, repeats: int = 5, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(train, test)`` episode positions for ``repeats`` x ``folds``-fold CV, split by episode.

    Successful and failed episodes are shuffled separately and dealt round-robin, so every fold holds
    about the same share of successes (a fold with none could not learn the terminal stage).
    """
    if folds < 2:
        raise ValueError(f"folds must be >= 2, got {folds}")
    if len(dataset.episodes) < folds:
        raise ValueError(f"{folds}-fold cross-validation needs at least {folds} episodes; the dataset has {len(dataset.episodes)}.")
    rng = np.random.default_rng(seed)
    succeeded = np.array([i for i, ep in enumerate(dataset.episodes) if ep.success], dtype=np.int64)
    failed = np.array([i for i, ep in enumerate(dataset.episodes) if not ep.success], dtype=np.int64)
    out = []
    for _ in range(repeats):
        order = np.r_[rng.permutation(succeeded), rng.permutation(failed)].astype(np.int64)
        assign = np.arange(len(order)) % folds
        offset = int(rng.integers(folds))  # which fold the odd episode of each group lands in
        assign = (assign + offset) % folds
        for f in range(folds):
            out.append((np.sort(order[assign != f]), np.sort(order[assign == f])))
    return out


def cross_validate(
    dataset,
    config: StageTerminalConfig,
    *,
    folds: int = 2,
    repeats: int = 5,
    seed: int = 0,
    base_features: np.ndarray | None = None,
    fold_features: list[np.ndarray] | None = None,
    traces: int = 3,
) -> EvalReport:
    """Stage and terminal accuracy of ``config`` under repeated k-fold CV, split by episode.

    Stage accuracy counts the frames whose predicted stage (``0..S-1``) equals the ground truth (the
    frame after the last stage belongs to the last stage); reported raw (per frame), smoothed
    (``config.smoothing``, or 5 when that is 1) and monotone (stage-order logic). Terminal accuracy
    is per frame, with the balanced accuracy beside it (terminal frames are rare, so accuracy alone
    rewards "never"); ``episode_success_acc`` is whether "any frame predicted terminal" matches the
    episode's success. ``traces`` episodes of the first test fold keep their per-step predictions.

    ``base_features`` (a fixed feature of every frame) or ``fold_features`` (per fold, every frame's
    feature from a trainable feature fitted on that fold's training episodes, see
    :func:`fold_trained_features`) avoid recomputing features for each classifier.
    """
    from sklearn.metrics import balanced_accuracy_score, confusion_matrix

    from stagegym.data import Dataset

    ds: Dataset = dataset
    s = ds.num_stages
    model0 = StageTerminalModel(config)
    keys = model0.obs_keys
    all_frames = ds.frames(keys=keys)
    if base_features is None and not model0.feature.trainable:
        base_features = model0.feature.transform_sequence(all_frames.obs, all_frames.episode)
    smooth_w = config.smoothing if config.smoothing > 1 else 5
    results: list[FoldResult] = []
    kept_traces: list[dict[str, Any]] = []
    splits = episode_folds(ds, folds, repeats, seed)
    if fold_features is not None and len(fold_features) != len(splits):
        raise ValueError(f"fold_features has {len(fold_features)} entries for {len(splits)} folds")
    for n_fold, (train, test) in enumerate(splits):
        if fold_features is not None:
            base_features = fold_features[n_fold]
        model = StageTerminalModel(replace(config))
        t0 = time.perf_counter()
        model.fit(
            ds.select(train),
            base_features=None if base_features is None else rows_of(ds, train, base_features),
            feature_fitted=fold_features is not None,
        )
        fit_s = time.perf_counter() - t0
        test_ds = ds.select(test)
        tf = test_ds.frames(keys=keys)
        pred = model.predict_frames(tf.obs, tf.episode, None if base_features is None else rows_of(ds, test, base_features))
        y = tf.stage_class(s)
        term = tf.terminal
        raw, smooth, mono = [], [], []
        ep_ok = []
        tb = np.cumsum([0] + [ep.num_frames for ep in test_ds.episodes])
        # plot one episode of each kind first (a success, a mistake, random), then the rest in order
        first_of_kind = {ep.kind: j for j, ep in reversed(list(enumerate(test_ds.episodes)))}
        trace_order = sorted(first_of_kind.values()) + [j for j in range(len(test_ds.episodes)) if j not in first_of_kind.values()]
        trace_ids = set(trace_order[:traces]) if n_fold == 0 else set()
        for j, ep in enumerate(test_ds.episodes):
            sl = slice(tb[j], tb[j + 1])
            ps, pt, xs = pred["p_stage"][sl], pred["p_terminal"][sl], pred["features"][sl]
            raw.append(ps.argmax(1))
            smooth.append(model.rewards_from_probabilities(ps, pt, xs, smoothing=smooth_w, monotone=False).stage)
            mono_out = model.rewards_from_probabilities(ps, pt, xs, monotone=True)
            mono.append(mono_out.stage)
            ep_ok.append(bool((pt >= 0.5).any()) == bool(ep.success))
            if j in trace_ids:
                used = model.rewards_from_probabilities(ps, pt, xs)
                kept_traces.append({
                    "episode": ep.id, "kind": ep.kind, "success": ep.success, "stage_true": y[sl].tolist(),
                    "stage_pred": used.stage.tolist(), "stage_raw": ps.argmax(1).tolist(), "stage_monotone": mono_out.stage.tolist(),
                    "reward": used.reward.tolist(), "terminal_prob": pt.tolist(), "terminal_true": term[sl].tolist(),
                })  # fmt: skip
        raw_c, smooth_c, mono_c = np.concatenate(raw), np.concatenate(smooth), np.concatenate(mono)
        tr_frames = ds.select(train).frames(keys=keys)
        tr_pred = model.predict_frames(tr_frames.obs, tr_frames.episode, None if base_features is None else rows_of(ds, train, base_features))
        t_pred = pred["p_terminal"] >= 0.5
        results.append(
            FoldResult(
                stage_acc=float((raw_c == y).mean()),
                stage_acc_smoothed=float((smooth_c == y).mean()),
                stage_acc_monotone=float((mono_c == y).mean()),
                stage_acc_train=float((tr_pred["p_stage"].argmax(1) == tr_frames.stage_class(s)).mean()),
                terminal_acc=float((t_pred == term).mean()),
                terminal_bacc=float(balanced_accuracy_score(term, t_pred)) if term.any() and (~term).any() else float("nan"),
                episode_success_acc=float(np.mean(ep_ok)),
                stage_confusion=confusion_matrix(y, raw_c, labels=np.arange(s)),
                terminal_confusion=confusion_matrix(term, t_pred, labels=[False, True]),
                fit_seconds=fit_s,
            )
        )
    return EvalReport(config, results, tuple(ds.meta.stage_names), kept_traces)


def fold_trained_features(dataset, config: StageTerminalConfig, *, folds: int = 2, repeats: int = 5, seed: int = 0) -> list[np.ndarray]:
    """For a trainable feature: per CV fold, train it on the fold's training episodes and return its
    features of every frame (test frames included, as the fitted feature would see them)."""
    out = []
    for train, _ in episode_folds(dataset, folds, repeats, seed):
        feat = make_feature(config.feature, **config.feature_kwargs)
        keys = tuple(sorted(set(feat.inputs)))
        tr = dataset.select(train).frames(keys=keys)
        feat.fit(tr.obs, tr.stage_class(dataset.num_stages), tr.episode)
        allf = dataset.frames(keys=keys)
        out.append(feat.transform_sequence(allf.obs, allf.episode))
    return out


def paper_table(
    dataset,
    features: Sequence[str] = ("hog", "cnn", "tcn", "depth"),
    classifiers: Sequence[str] = CLASSIFIERS,
    *,
    folds: int = 2,
    repeats: int = 5,
    seed: int = 0,
    feature_kwargs: dict[str, dict[str, Any]] | None = None,
    config_kwargs: dict[str, Any] | None = None,
) -> tuple[str, dict[tuple[str, str], EvalReport]]:
    """A feature x classifier table of CV accuracies in the layout of the paper's Table 2, as markdown.

    Columns: test stage accuracy (all ``S`` stages), with smoothing and stage order, train stage
    accuracy (the paper's overfitting signal), and terminal accuracy / balanced accuracy of the same
    classifier. Fixed features are computed once per feature and a trainable one (TCN) once per fold,
    shared by the classifiers.
    """
    feature_kwargs = feature_kwargs or {}
    reports: dict[tuple[str, str], EvalReport] = {}
    s = dataset.num_stages
    lines = [
        f"Stage discovery accuracy [%] on {dataset.meta.env_id} ({len(dataset)} episodes, {dataset.total_frames} frames), "
        f"{folds}-fold cross-validation repeated {repeats} times, split by episode; mean (std) over {folds * repeats} test folds.",
        "",
        f"| Feature | Classifier | {s} stages (test) | smoothed | monotone | train | terminal acc | terminal bal. acc |",
        "|---|---|--:|--:|--:|--:|--:|--:|",
    ]
    for feat in features:
        base, per_fold = None, None
        for n, clf in enumerate(classifiers):
            cfg = StageTerminalConfig(feature=feat, feature_kwargs=feature_kwargs.get(feat, {}), classifier=clf, seed=seed, **(config_kwargs or {}))
            trainable = make_feature(feat, **cfg.feature_kwargs).trainable
            if trainable and per_fold is None:
                per_fold = fold_trained_features(dataset, cfg, folds=folds, repeats=repeats, seed=seed)
            if not trainable and base is None:
                m = StageTerminalModel(cfg)
                fr = dataset.frames(keys=m.obs_keys)
                base = m.feature.transform_sequence(fr.obs, fr.episode)
            rep = cross_validate(dataset, cfg, folds=folds, repeats=repeats, seed=seed, base_features=base, fold_features=per_fold, traces=0)
            reports[(feat, clf)] = rep

            def pct(metric: str) -> str:
                m_, s_ = rep.mean(metric), rep.std(metric)
                return "n/a" if math.isnan(m_) else f"{100 * m_:.0f} ({100 * s_:.0f})"

            label = {"hog": "HOG", "cnn": "CNN (EffNet-Lite0, selected)", "tcn": "TCN", "depth": "Depth"}.get(feat, feat)
            lines.append(
                f"| {label if n == 0 else ''} | {clf.upper()} | {pct('stage_acc')} | {pct('stage_acc_smoothed')} | "
                f"{pct('stage_acc_monotone')} | {pct('stage_acc_train')} | {pct('terminal_acc')} | {pct('terminal_bacc')} |"
            )
    return "\n".join(lines) + "\n", reports


def plot_traces(report: EvalReport, path: str | Path, title: str = "") -> Path:
    """PNG of predicted vs true stage and the cumulative reward against time for the kept episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = report.traces
    if not traces:
        raise ValueError("the report has no traces to plot (cross_validate(..., traces=3))")
    fig, axes = plt.subplots(len(traces), 1, figsize=(8, 2.4 * len(traces)), squeeze=False)
    for ax, tr in zip(axes[:, 0], traces):
        t = np.arange(len(tr["stage_true"]))
        ax.step(t, tr["stage_true"], where="post", color="k", lw=1.5, label="true stage")
        ax.step(t, tr["stage_pred"], where="post", color="tab:blue", lw=1.2, label="predicted stage")
        ax.set_ylabel("stage")
        ax.set_yticks(range(len(report.stage_names)))
        ax.set_yticklabels(report.stage_names, fontsize=7)
        ax2 = ax.twinx()
        ax2.plot(t, np.cumsum(tr["reward"]), color="tab:red", lw=1.2, label="cumulative reward")
        ax2.set_ylabel("cum. reward", color="tab:red")
        ax.set_title(f"episode {tr['episode']} ({tr['kind']}, {'success' if tr['success'] else 'failure'})", fontsize=9)
        lines = ax.get_legend_handles_labels()
        lines2 = ax2.get_legend_handles_labels()
        ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("step")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
