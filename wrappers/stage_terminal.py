"""Stage-based + terminal visual rewards (the pile-loading paper, Sec. 3; Sermanet et al.'s perceptual reward).

Two classifiers look at features of each camera frame (:mod:`stagegym.wrappers.features`):

* a **stage classifier** (KNN, one-vs-one SVM or random forest) predicts the stage being worked on,
  ``0..S-1``, trained on the ground-truth stage labels of demonstrations;
* a **terminal classifier** predicts whether the task is complete (``is_success``); the same three
  scikit-learn classifiers, or the paper's **Siamese** network on frame stacks (cross-entropy +
  contrastive loss, weights 0.6 / 0.4, margin 0.3).

The reward of a frame (``reward="cumulative"``, the paper's Eq. 2)::

    r = w_stage * stage_reward + w_terminal * terminal_reward

with ``stage_reward`` the predicted stage over ``S - 1`` (``stage_reward="hard"``) or the
probability-weighted stage ``sum_k p_k k / (S - 1)`` (``"expected"``, the default: it moves smoothly as
the classifier grows confident), in [0, 1]; ``terminal_reward`` 1 when the terminal classifier says
complete (``"hard"``) or its probability (``"prob"``). Defaults ``w_stage = w_terminal = 1``, so
finishing is worth as much as all stages before it; the weights are the knobs of that trade-off.

Options on the stage sequence, per episode: ``smoothing = w`` averages the class probabilities of
the last ``w`` frames; ``monotone = True`` never lets the stage go back and moves it forward only
once ``hysteresis`` consecutive frames all predict a later stage (it then moves to the smallest of
them). ``rewards eval`` reports stage accuracy raw, smoothed and monotone.

``reward="perceptual"`` is Sermanet et al.'s (2017) perceptual reward as the paper describes it: the
distance ``d`` of the frame's (selected, standardised) features to the mean of its predicted
stage's cluster, turned into a similarity ``exp(-d / 2)``, scaled by ``2 ** stage`` (normalised by
``2 ** (S - 1)`` into [0, 1]).

The model reads observations only, never the env's ground-truth ``info``. Files are zips of JSON,
safetensors arrays and skops-serialised scikit-learn estimators, loaded with an explicit list of
trusted types: nothing in a model file can run code.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
import zipfile
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym.wrappers.base import LearnedReward, RewardModel, RewardOutput, _batch
from stagegym.wrappers.features import Feature, FrameHistory, feature_from_state, make_feature, stack_indices
from stagegym.wrappers.features.select import ZScoreSelector

MODEL_FORMAT = "stagegym-stage-terminal"
MODEL_VERSION = 1
CLASSIFIERS = ("knn", "svm", "rf")
TERMINALS = (*CLASSIFIERS, "siamese")
#: the only types a stage-terminal model file may contain beyond skops' own trusted set
#: (scikit-learn's estimators and numpy): the Cython objects of KNN trees and decision trees
TRUSTED_SKLEARN_TYPES = (
    "sklearn.tree._tree.Tree",
    "sklearn.neighbors._kd_tree.KDTree",
    "sklearn.neighbors._ball_tree.BallTree",
    "sklearn.metrics._dist_metrics.EuclideanDistance64",
)
#: default number of features kept per class by z-score selection, per feature (None: keep all)
DEFAULT_SELECT_K: dict[str, int | None] = {"cnn": 200, "hog": None, "depth": None, "tcn": None}


class ModelFileError(ValueError):
    """A reward model file that is missing, corrupt, or not a stage-terminal model."""


_CONTROLLER = None


def _blas_limit(threads: int | None):
    """A context limiting BLAS threads (threadpoolctl; ~8 us per use with a cached controller)."""
    global _CONTROLLER
    if threads is None:
        return contextlib.nullcontext()
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=int(threads), user_api="blas")


# ---------------------------------------------------------------------------------------------- config
@dataclass
class StageTerminalConfig:
    """Everything that defines a stage-terminal reward model (stored in its file as JSON).

    Attributes:
        feature: ``hog``, ``depth``, ``cnn`` or ``tcn``; ``feature_kwargs`` its options.
        classifier: stage classifier, ``knn``, ``svm`` (one-vs-one, RBF) or ``rf``.
        terminal: terminal classifier, one of those or ``siamese``; None: same as ``classifier``.
        select_k: per-class top-k z-score selection (None: the feature's default, 0: off).
        w_stage, w_terminal: weights of the cumulative reward.
        reward: ``cumulative`` or ``perceptual``.
        stage_reward: ``expected`` or ``hard``; terminal_reward: ``hard`` or ``prob``.
        smoothing: window (frames) of the moving average of stage probabilities (1: none).
        monotone, hysteresis: stage-order logic (see the module docstring).
        train_kinds: episode kinds to train on (None: all, negatives included).
        knn_neighbors, svm_c, rf_trees, rf_max_depth: classifier settings.
        siamese_stack, siamese_steps: the Siamese terminal network's frame stack and training steps.
        seed: seeds every random choice of fitting.
        blas_threads: BLAS threads while scoring (None: the process default). One frame per step
            gains nothing from threads, and on a busy machine OpenBLAS threads fighting for cores made
            one KNN distance product 10x slower (4 ms instead of 0.3 ms).
    """

    feature: str = "hog"
    feature_kwargs: dict[str, Any] = field(default_factory=dict)
    classifier: str = "rf"
    terminal: str | None = None
    select_k: int | None = None
    w_stage: float = 1.0
    w_terminal: float = 1.0
    reward: str = "cumulative"
    stage_reward: str = "expected"
    terminal_reward: str = "hard"
    smoothing: int = 1
    monotone: bool = False
    hysteresis: int = 3
    train_kinds: list[str] | None = None
    knn_neighbors: int = 5
    svm_c: float = 10.0
    rf_trees: int = 100
    rf_max_depth: int | None = 16
    siamese_stack: int = 3
    siamese_steps: int = 300
    seed: int = 0
    blas_threads: int | None = 1

    #: options that change how a fitted model scores, not what it learned (make_stage_terminal kwargs)
    RUNTIME = ("w_stage", "w_terminal", "reward", "stage_reward", "terminal_reward", "smoothing", "monotone", "hysteresis", "blas_threads")

    def __post_init__(self) -> None:
        if self.classifier not in CLASSIFIERS:
            raise ValueError(f"classifier={self.classifier!r} is not one of {CLASSIFIERS}")
        if self.terminal is None:
            self.terminal = self.classifier
        if self.terminal not in TERMINALS:
            raise ValueError(f"terminal={self.terminal!r} is not one of {TERMINALS}")
        if self.reward not in ("cumulative", "perceptual"):
            raise ValueError(f"reward={self.reward!r} must be 'cumulative' or 'perceptual'")
        if self.stage_reward not in ("expected", "hard"):
            raise ValueError(f"stage_reward={self.stage_reward!r} must be 'expected' or 'hard'")
        if self.terminal_reward not in ("hard", "prob"):
            raise ValueError(f"terminal_reward={self.terminal_reward!r} must be 'hard' or 'prob'")
        if self.smoothing < 1 or self.hysteresis < 1:
            raise ValueError(f"smoothing and hysteresis must be >= 1, got {self.smoothing}, {self.hysteresis}")
        if self.select_k is None:
            self.select_k = DEFAULT_SELECT_K.get(self.feature)
        if self.select_k == 0:
            self.select_k = None
        make_feature(self.feature, **self.feature_kwargs)  # validates the name and kwargs early

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> StageTerminalConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})


# ---------------------------------------------------------------------------------------------- classifiers
def make_classifier(kind: str, cfg: StageTerminalConfig, *, binary: bool = False):
    """A scikit-learn estimator for ``kind``; distance-based ones standardise their input first.

    Terminal classifiers (``binary``) weight classes by inverse frequency (terminal frames are a few
    per successful episode); KNN, which cannot, weights neighbours by distance instead.
    """
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    weight = "balanced" if binary else None
    if kind == "knn":
        clf = KNeighborsClassifier(n_neighbors=cfg.knn_neighbors, weights="distance" if binary else "uniform", algorithm="brute")
        return Pipeline([("scale", StandardScaler()), ("clf", clf)])
    if kind == "svm":
        # SVC trains one-vs-one classifiers whatever the shape; "ovr" only aggregates their votes per class
        clf = SVC(C=cfg.svm_c, kernel="rbf", gamma="scale", decision_function_shape="ovr", class_weight=weight)
        return Pipeline([("scale", StandardScaler()), ("clf", clf)])
    if kind == "rf":
        return RandomForestClassifier(
            n_estimators=cfg.rf_trees, max_depth=cfg.rf_max_depth, class_weight=weight, n_jobs=1, random_state=cfg.seed
        )
    raise ValueError(f"unknown classifier {kind!r}; choose one of {CLASSIFIERS}")


class FastForest:
    """A fitted random forest as flat arrays, traversed for all trees at once in numpy.

    scikit-learn's ``predict_proba`` costs ~6 ms for one sample with 100 trees (a joblib dispatch and
    a call per tree), twice a pixel env step; this costs ~0.1 ms and returns the same probabilities
    (the tests check equality). Leaves get threshold +inf and themselves as left child, so every
    tree can take the same number of steps; the loop stops once all samples sit in leaves.
    """

    def __init__(self, forest, n_classes: int) -> None:
        feats, thr, children, values, roots = [], [], [], [], []
        offset = 0
        classes = np.asarray(forest.classes_).astype(np.int64)
        for est in forest.estimators_:
            t = est.tree_
            n = t.node_count
            leaf = t.children_left < 0
            own = np.arange(n) + offset
            feats.append(np.where(leaf, 0, t.feature).astype(np.intp))
            thr.append(np.where(leaf, np.inf, t.threshold).astype(np.float64))
            left = np.where(leaf, own, t.children_left + offset)
            right = np.where(leaf, own, t.children_right + offset)
            children.append(np.stack([left, right], axis=1).ravel())
            v = t.value[:, 0, :].astype(np.float64)
            v = v / np.maximum(v.sum(1, keepdims=True), 1e-300)
            full = np.zeros((n, n_classes))
            full[:, classes] = v
            values.append(full)
            roots.append(offset)
            offset += n
        self.feature = np.concatenate(feats)
        self.threshold = np.concatenate(thr)
        self.children = np.concatenate(children).astype(np.intp)  # [left_0, right_0, left_1, right_1, ...]
        self.is_leaf = np.concatenate([est.tree_.children_left < 0 for est in forest.estimators_])
        self.value = np.concatenate(values)
        self.roots = np.asarray(roots, dtype=np.intp)
        self.depth = max(int(est.tree_.max_depth) for est in forest.estimators_)

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        # trees compare float32 inputs with float64 thresholds
        x = np.asarray(x, dtype=np.float32).astype(np.float64)
        b, d = x.shape
        trees = len(self.roots)
        flat = x.ravel()
        offset = np.repeat(np.arange(b, dtype=np.intp) * d, trees)
        node = np.tile(self.roots, b)
        for step in range(self.depth):
            right = flat.take(offset + self.feature.take(node)) > self.threshold.take(node)
            node = self.children.take(2 * node + right)
            if step % 4 == 3 and self.is_leaf.take(node).all():
                break
        return self.value[node].reshape(b, trees, -1).mean(axis=1)


class FastKNN:
    """Brute-force KNN (uniform or distance weights) over a fitted pipeline's scaled training set.

    Same answers as the pipeline (up to ties in distance) without scikit-learn's per-call checks,
    which dominate for one sample (~0.9 ms vs ~0.05 ms).
    """

    def __init__(self, pipeline, n_classes: int) -> None:
        scaler, knn = pipeline.named_steps["scale"], pipeline.named_steps["clf"]
        self.mean = scaler.mean_.astype(np.float64)
        self.scale = scaler.scale_.astype(np.float64)
        self.x = np.asarray(knn._fit_X, dtype=np.float64)
        self.sq = (self.x**2).sum(1)
        self.y = np.asarray(knn.classes_)[knn._y].astype(np.int64)
        self.k = min(knn.n_neighbors, len(self.x))
        self.distance = knn.weights == "distance"
        self.n_classes = n_classes

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        z = (np.asarray(x, dtype=np.float64) - self.mean) / self.scale
        d2 = np.maximum((z**2).sum(1)[:, None] - 2 * z @ self.x.T + self.sq[None, :], 0.0)
        idx = np.argpartition(d2, self.k - 1, axis=1)[:, : self.k]
        labels = self.y[idx]
        if self.distance:
            dist = np.sqrt(np.take_along_axis(d2, idx, 1))
            exact = dist <= 1e-12
            w = np.where(exact.any(1, keepdims=True), exact.astype(float), 1.0 / np.maximum(dist, 1e-12))
        else:
            w = np.ones_like(labels, dtype=float)
        out = np.zeros((len(z), self.n_classes))
        np.add.at(out, (np.arange(len(z))[:, None], labels), w)
        return out / out.sum(1, keepdims=True)


#: what a saved classifier of each kind must be (outer type, final estimator), checked on load
_EXPECTED_TYPES = {"knn": ("Pipeline", "KNeighborsClassifier"), "svm": ("Pipeline", "SVC"), "rf": ("RandomForestClassifier", "RandomForestClassifier")}


class ClassifierHead:
    """A fitted scikit-learn classifier with probabilities over a fixed class list ``0..n_classes-1``.

    Classes missing from a training fold get probability 0. SVMs are not probabilistic: their
    one-vs-one votes, aggregated per class with their confidences (scikit-learn's ``ovr`` decision
    values), go through a softmax: the argmax is ``SVC.predict`` except where the votes tie (there
    ``predict`` takes the lowest class and the aggregated values the more confident one).
    """

    def __init__(self, kind: str, estimator, n_classes: int) -> None:
        self.kind = kind
        self.estimator = estimator
        self.n_classes = int(n_classes)
        self.classes = np.asarray(estimator.classes_).astype(np.int64)
        self._fast = None
        if kind == "rf":
            self._fast = FastForest(estimator, self.n_classes)
        elif kind == "knn":
            self._fast = FastKNN(estimator, self.n_classes)

    @classmethod
    def fit(cls, kind: str, x: np.ndarray, y: np.ndarray, n_classes: int, cfg: StageTerminalConfig, *, binary: bool = False) -> ClassifierHead:
        est = make_classifier(kind, cfg, binary=binary)
        if kind == "knn":
            est.set_params(clf__n_neighbors=min(cfg.knn_neighbors, len(x)))
        est.fit(x, y)
        return cls(kind, est, n_classes)

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        if len(x) == 0:
            return np.zeros((0, self.n_classes))
        if self._fast is not None:
            return self._fast.predict_proba(x)
        if len(self.classes) == 1:
            p = np.zeros((len(x), self.n_classes))
            p[:, self.classes[0]] = 1.0
            return p
        dec = np.asarray(self.estimator.decision_function(x), dtype=np.float64)
        if dec.ndim == 1:  # binary: positive means classes[1]
            dec = np.stack([-dec, dec], axis=1)
        e = np.exp(dec - dec.max(1, keepdims=True))
        p = np.zeros((len(x), self.n_classes))
        p[:, self.classes] = e / e.sum(1, keepdims=True)
        return p

    def to_bytes(self) -> bytes:
        import skops.io as sio

        return sio.dumps(self.estimator)

    @classmethod
    def from_bytes(cls, kind: str, data: bytes, n_classes: int, where: str) -> ClassifierHead:
        import skops.io as sio

        try:
            untrusted = sio.get_untrusted_types(data=data)
        except Exception as exc:  # noqa: BLE001 - skops raises zip/json errors for a corrupt entry
            raise ModelFileError(f"{where}: the classifier entry is corrupt ({type(exc).__name__}: {exc}).") from exc
        unknown = sorted(set(untrusted) - set(TRUSTED_SKLEARN_TYPES))
        if unknown:
            raise ModelFileError(
                f"{where}: the classifier contains types outside the trusted list ({unknown}); refusing to load it. "
                "Refit the model with `stagegym rewards fit` rather than loading a file of unknown origin."
            )
        est = sio.loads(data, trusted=list(untrusted))
        expected, final = _EXPECTED_TYPES[kind]
        last = est.steps[-1][1] if type(est).__name__ == "Pipeline" else est
        if type(est).__name__ != expected or type(last).__name__ != final or not hasattr(est, "classes_"):
            raise ModelFileError(f"{where}: the {kind} classifier entry holds a fitted {type(est).__name__}, expected a fitted {expected}.")
        return cls(kind, est, n_classes)


# ---------------------------------------------------------------------------------------------- siamese
class SiameseTerminal:
    """The paper's Siamese terminal classifier (Sec. 3.2.2) on stacks of ``stack`` frames at 64x64.

    A shared conv encoder embeds both frames of a pair (unit vectors); a linear head classifies each
    embedding as terminal or not. Loss ``0.6 * CE + 0.4 * contrastive``, the contrastive term
    ``y D^2 + (1 - y) max(0, m - D)^2`` (Hadsell et al.) with ``D`` the embedding distance, ``y = 1``
    for a same-class pair and margin ``m = 0.3``. Pairs are drawn class-balanced (terminal frames are
    rare) with random shifts of up to 4 pixels as augmentation (the paper also augments).
    """

    def __init__(self, stack: int = 3, size: int = 64, dim: int = 32, steps: int = 300, batch: int = 32,
                 lr: float = 1e-3, margin: float = 0.3, weights: tuple[float, float] = (0.6, 0.4), seed: int = 0) -> None:  # fmt: skip
        self.stack, self.size, self.dim, self.steps, self.batch = int(stack), int(size), int(dim), int(steps), int(batch)
        self.lr, self.margin, self.weights, self.seed = float(lr), float(margin), (float(weights[0]), float(weights[1])), int(seed)
        self._net = None
        self.losses: list[float] = []

    def config(self) -> dict[str, Any]:
        return {"stack": self.stack, "size": self.size, "dim": self.dim, "steps": self.steps, "batch": self.batch,
                "lr": self.lr, "margin": self.margin, "weights": list(self.weights), "seed": self.seed}  # fmt: skip

    def _build(self):
        import torch
        from torch import nn

        from stagegym.wrappers.features.tcn import _encoder

        class Net(nn.Module):
            def __init__(self, c: int, d: int) -> None:
                super().__init__()
                self.encoder = _encoder(c, d)
                self.head = nn.Linear(d, 2)

            def embed(self, x):
                return nn.functional.normalize(self.encoder(x), dim=1)

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self._net = Net(3 * self.stack, self.dim)
        return self._net

    def _prep(self, frames: np.ndarray):
        from stagegym.wrappers.features.tcn import frames_to_tensor

        return frames_to_tensor(frames, self.size)

    def fit(self, pixels: np.ndarray, terminal: np.ndarray, episodes: np.ndarray) -> SiameseTerminal:
        import torch
        import torch.nn.functional as F

        terminal = np.asarray(terminal, dtype=bool)
        pos, neg = np.flatnonzero(terminal), np.flatnonzero(~terminal)
        if len(pos) == 0 or len(neg) == 0:
            raise ValueError("the Siamese terminal classifier needs terminal and non-terminal frames; add successful demonstrations.")
        frames = self._prep(pixels)
        index = torch.as_tensor(stack_indices(episodes, self.stack))
        rng = np.random.default_rng(self.seed)
        net = self._build().train()
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        w_ce, w_c = self.weights
        half = self.batch // 2
        self.losses = []
        for _ in range(self.steps):
            a = np.r_[rng.choice(pos, half), rng.choice(neg, self.batch - half)]
            same = rng.random(self.batch) < 0.5
            a_pos = terminal[a]
            b = np.where(same == a_pos, rng.choice(pos, self.batch), rng.choice(neg, self.batch))
            x1 = self._augment(frames[index[torch.as_tensor(a)]], rng)
            x2 = self._augment(frames[index[torch.as_tensor(b)]], rng)
            e1, e2 = net.embed(x1), net.embed(x2)
            logits = net.head(torch.cat([e1, e2]))
            labels = torch.as_tensor(np.r_[terminal[a], terminal[b]].astype(np.int64))
            ce = F.cross_entropy(logits, labels)
            dist = (e1 - e2).pow(2).sum(1).add(1e-12).sqrt()
            y = torch.as_tensor((terminal[a] == terminal[b]).astype(np.float32))
            contrastive = (y * dist.pow(2) + (1 - y) * torch.relu(self.margin - dist).pow(2)).mean()
            loss = w_ce * ce + w_c * contrastive
            opt.zero_grad()
            loss.backward()
            opt.step()
            self.losses.append(float(loss.detach()))
        net.eval()
        return self

    def _augment(self, stacks, rng: np.random.Generator, pad: int = 4):
        """Random shift of up to ``pad`` pixels (the same for all frames of a stack); (B, d, 3, S, S) -> (B, 3d, S, S)."""
        import torch.nn.functional as F

        b = stacks.shape[0]
        x = stacks.reshape(b, -1, self.size, self.size)
        padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
        dy, dx = rng.integers(0, 2 * pad + 1, size=2)
        return padded[:, :, dy : dy + self.size, dx : dx + self.size]

    def predict_proba(self, stacks: np.ndarray) -> np.ndarray:
        """``(B, 2)`` probabilities for uint8 stacks ``(B, stack, H, W, 3)``."""
        import torch

        if self._net is None:
            raise RuntimeError("SiameseTerminal used before fit or load")
        b = stacks.shape[0]
        with torch.inference_mode():
            x = self._prep(stacks.reshape(b * self.stack, *stacks.shape[2:])).reshape(b, -1, self.size, self.size)
            return self._net.head(self._net.embed(x)).softmax(1).numpy().astype(np.float64)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: v.detach().numpy() for k, v in self._net.state_dict().items()} if self._net is not None else {}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        import torch

        net = self._build()
        net.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in arrays.items()})
        net.eval()


# ---------------------------------------------------------------------------------------------- stage sequence
class StageFilter:
    """Per-episode post-processing of stage probabilities: moving average and stage-order logic."""

    def __init__(self, num_stages: int, smoothing: int = 1, monotone: bool = False, hysteresis: int = 3) -> None:
        self.num_stages = num_stages
        self.smoothing = smoothing
        self.monotone = monotone
        self.hysteresis = hysteresis
        self.reset()

    def reset(self) -> None:
        self._probs: deque[np.ndarray] = deque(maxlen=self.smoothing)
        self._raw: deque[int] = deque(maxlen=self.hysteresis)
        self.stage = 0

    def step(self, probs: np.ndarray) -> tuple[int, np.ndarray]:
        """Feed one frame's probabilities; return (stage, smoothed probabilities)."""
        self._probs.append(np.asarray(probs, dtype=np.float64))
        smooth = np.mean(self._probs, axis=0)
        pred = int(np.argmax(smooth))
        if not self.monotone:
            self.stage = pred
            return pred, smooth
        self._raw.append(pred)
        if len(self._raw) == self.hysteresis and min(self._raw) > self.stage:
            self.stage = min(self._raw)
        return self.stage, smooth

    def run(self, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A whole episode (after a reset): ``(stages (T,), smoothed probabilities (T, S))``."""
        self.reset()
        stages, smooth = np.zeros(len(probs), dtype=np.int64), np.zeros_like(probs, dtype=np.float64)
        for t, p in enumerate(probs):
            stages[t], smooth[t] = self.step(p)
        return stages, smooth


# ---------------------------------------------------------------------------------------------- the model
class StageTerminalModel(RewardModel):
    """Stage classifier + terminal classifier over one visual feature; see the module docstring.

    ``score(observations)`` treats its batch as *consecutive* observations of the current episode
    (smoothing, stage order and frame stacks carry over between calls until :meth:`reset`); use one
    model per env for vector envs. ``score_episode`` scores a whole episode from a reset.
    """

    name = "stage-terminal"

    def __init__(self, config: StageTerminalConfig | None = None, **kwargs: Any) -> None:
        if config is not None and kwargs:
            raise TypeError("pass either a StageTerminalConfig or keyword options, not both")
        self.config = config if config is not None else StageTerminalConfig(**kwargs)
        self.feature: Feature = make_feature(self.config.feature, **self.config.feature_kwargs)
        self.meta: dict[str, Any] = {}
        self.num_stages = 0
        self.select_stage: ZScoreSelector | None = None
        self.select_terminal: ZScoreSelector | None = None
        self.stage_head: ClassifierHead | None = None
        self.terminal_head: ClassifierHead | None = None
        self.siamese: SiameseTerminal | None = None
        self.terminal_constant: float | None = None
        self.perceptual_mean: np.ndarray | None = None
        self.perceptual_std: np.ndarray | None = None
        self.fit_seconds: dict[str, float] = {}
        self._history = FrameHistory(self._history_len())
        self._filter = StageFilter(1)

    # ------------------------------------------------------------------ fitting
    @property
    def fitted(self) -> bool:
        return self.stage_head is not None

    def _history_len(self) -> int:
        return max(self.feature.stack, self.config.siamese_stack if self.config.terminal == "siamese" else 1)

    def _obs_keys(self) -> tuple[str, ...]:
        keys = set(self.feature.inputs)
        if self.config.terminal == "siamese":
            keys.add("pixels")
        return tuple(sorted(keys))

    def fit(self, dataset: Any, *, base_features: np.ndarray | None = None, feature_fitted: bool = False) -> StageTerminalModel:
        """Fit on a :class:`stagegym.data.Dataset` (or a path to one).

        ``base_features`` (rows aligned with ``dataset.frames()``) skips recomputing a fixed feature,
        as cross-validation does; it is ignored for trainable features, which train on this dataset,
        unless ``feature_fitted`` says they were computed by one already trained on exactly these
        episodes (cross-validation shares one TCN per fold among the classifiers that way; the model's
        own ``feature`` then stays untrained, so such a model is for evaluation, not for saving).
        """
        from stagegym.data import Dataset, load

        ds: Dataset = load(dataset) if isinstance(dataset, (str, Path)) else dataset
        if self.config.train_kinds is not None:
            keep = [i for i, ep in enumerate(ds.episodes) if ep.kind in self.config.train_kinds]
            if base_features is not None:
                base_features = _rows_of(ds, keep, base_features)
            ds = ds.select(keep)
        if not ds.episodes:
            raise ValueError("no episodes to fit on (check train_kinds and the dataset)")
        cfg = self.config
        self.meta = {
            "env_id": ds.meta.env_id, "width": ds.meta.width, "height": ds.meta.height, "camera": ds.meta.camera,
            "stage_names": list(ds.meta.stage_names), "env_kwargs": ds.meta.env_kwargs,
        }  # fmt: skip
        self.num_stages = s = ds.meta.num_stages
        frames = ds.frames(keys=self._obs_keys())
        y_stage = frames.stage_class(s)
        y_term = frames.terminal.astype(np.int64)
        t0 = time.perf_counter()
        if self.feature.trainable and not feature_fitted:
            self.feature.fit(frames.obs, y_stage, frames.episode)
            base_features = None
        if feature_fitted and base_features is None:
            raise ValueError("feature_fitted=True needs base_features")
        feats = base_features if base_features is not None else self.feature.transform_sequence(frames.obs, frames.episode)
        if len(feats) != len(frames):
            raise ValueError(f"base_features has {len(feats)} rows for {len(frames)} frames")
        t1 = time.perf_counter()
        xs = self._select(feats, y_stage, "stage")
        self.stage_head = ClassifierHead.fit(cfg.classifier, xs, y_stage, s, cfg)
        mean = np.zeros((s, xs.shape[1]))
        std = np.ones((s, xs.shape[1]))
        floor = 1e-3 * (xs.std(0) + 1e-6)
        for k in range(s):
            rows = xs[y_stage == k]
            if len(rows):
                mean[k], std[k] = rows.mean(0), np.maximum(rows.std(0), floor)
        self.perceptual_mean, self.perceptual_std = mean, std
        t2 = time.perf_counter()
        self.terminal_head, self.siamese, self.terminal_constant = None, None, None
        if y_term.min() == y_term.max():
            self.terminal_constant = float(y_term[0])  # no successful (or no unfinished) frames to learn from
        elif cfg.terminal == "siamese":
            self.siamese = SiameseTerminal(stack=cfg.siamese_stack, steps=cfg.siamese_steps, seed=cfg.seed)
            self.siamese.fit(frames.obs["pixels"], frames.terminal, frames.episode)
        else:
            xt = self._select(feats, y_term, "terminal")
            self.terminal_head = ClassifierHead.fit(cfg.terminal, xt, y_term, 2, cfg, binary=True)
        t3 = time.perf_counter()
        self.fit_seconds = {"feature": t1 - t0, "stage": t2 - t1, "terminal": t3 - t2}
        self._feature_external = bool(feature_fitted and self.feature.trainable)
        self._reset_runtime()
        return self

    def _select(self, feats: np.ndarray, labels: np.ndarray, which: str) -> np.ndarray:
        sel = None
        if self.config.select_k and len(np.unique(labels)) > 1:
            sel = ZScoreSelector(self.config.select_k).fit(feats, labels)
        setattr(self, f"select_{which}", sel)
        return sel.transform(feats) if sel is not None else feats

    # ------------------------------------------------------------------ scoring
    def _reset_runtime(self) -> None:
        cfg = self.config
        self._history = FrameHistory(self._history_len())
        self._filter = StageFilter(max(self.num_stages, 1), cfg.smoothing, cfg.monotone, cfg.hysteresis)

    def reset(self) -> None:
        self._history.reset()
        self._filter.reset()

    def set_options(self, **options: Any) -> StageTerminalModel:
        """Change how the fitted model scores (weights, reward kind, smoothing, stage order)."""
        unknown = sorted(set(options) - set(StageTerminalConfig.RUNTIME))
        if unknown:
            raise TypeError(f"unknown stage-terminal options {unknown}; these can be set on a fitted model: {list(StageTerminalConfig.RUNTIME)}")
        self.config = replace(self.config, **options)
        self._reset_runtime()
        return self

    def _as_obs(self, observations: Any) -> dict[str, np.ndarray]:
        obs = dict(observations) if isinstance(observations, dict) else {"pixels": np.asarray(observations)}
        self.feature.check_obs(obs)
        if "pixels" in self._obs_keys() and "pixels" not in obs:
            raise KeyError("the Siamese terminal classifier needs the 'pixels' observation; make the env with obs_mode='pixels' or 'pixels+state'.")
        out = {k: np.asarray(obs[k]) for k in self._obs_keys()}
        for key, arr in out.items():
            if arr.ndim != 4:
                raise ValueError(f"{key} must be batched (B, H, W, C); got shape {arr.shape} (add a leading batch axis)")
            if self.meta and arr.shape[1:3] != (self.meta["height"], self.meta["width"]):
                raise ValueError(
                    f"the model was fitted on {self.meta['width']}x{self.meta['height']} frames; got {key} of "
                    f"{arr.shape[2]}x{arr.shape[1]}. Make the env with width={self.meta['width']}, height={self.meta['height']}."
                )
        return out

    def probabilities(self, observations: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stage probabilities ``(B, S)``, terminal probabilities ``(B,)`` and the stage features
        ``(B, D')`` of a batch of consecutive observations (advances the frame history)."""
        if not self.fitted:
            raise RuntimeError("the model is not fitted: call fit(dataset) or StageTerminalModel.load(path)")
        obs = self._as_obs(observations)
        n_hist = self._history.d
        stacks = self._history.push(obs) if n_hist > 1 else None
        if self.feature.stack > 1:
            fin = {k: stacks[k][:, -self.feature.stack :] for k in self.feature.inputs}
        else:
            fin = {k: obs[k] for k in self.feature.inputs}
        feats = self.feature.transform(fin)
        return (*self._heads(feats, stacks if stacks is not None else obs), self._sel(feats, self.select_stage))

    @staticmethod
    def _sel(feats: np.ndarray, sel: ZScoreSelector | None) -> np.ndarray:
        return sel.transform(feats) if sel is not None else feats

    def _heads(self, feats: np.ndarray, obs_or_stacks: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        p_stage = self.stage_head.predict_proba(self._sel(feats, self.select_stage))
        if self.terminal_constant is not None:
            p_term = np.full(len(feats), self.terminal_constant)
        elif self.siamese is not None:
            px = obs_or_stacks["pixels"]
            p_term = self.siamese.predict_proba(px[:, -self.siamese.stack :])[:, 1]
        else:
            p_term = self.terminal_head.predict_proba(self._sel(feats, self.select_terminal))[:, 1]
        return p_stage, p_term

    def score(self, observations: Any) -> RewardOutput:
        with _blas_limit(self.config.blas_threads):
            p_stage, p_term, xs = self.probabilities(observations)
            return self._rewards(p_stage, p_term, xs, self._filter)

    def _rewards(self, p_stage: np.ndarray, p_term: np.ndarray, xs: np.ndarray, filt: StageFilter) -> RewardOutput:
        cfg, s = self.config, self.num_stages
        b = len(p_stage)
        stage = np.zeros(b, dtype=np.int64)
        value = np.zeros(b)
        for i in range(b):
            stage[i], smooth = filt.step(p_stage[i])
            value[i] = float(smooth @ np.arange(s)) if cfg.stage_reward == "expected" else float(stage[i])
            if cfg.monotone:
                value[i] = max(value[i], float(stage[i]))
        stage_reward = value / max(s - 1, 1)
        terminal_reward = (p_term >= 0.5).astype(np.float64) if cfg.terminal_reward == "hard" else p_term.astype(np.float64)
        d = (((xs - self.perceptual_mean[stage]) / self.perceptual_std[stage]) ** 2).mean(1)
        perceptual = np.exp2(stage - (s - 1)) * np.exp(-0.5 * d)
        if cfg.reward == "cumulative":
            reward = cfg.w_stage * stage_reward + cfg.w_terminal * terminal_reward
        else:
            reward = perceptual
        extras = {
            "stage_raw": p_stage.argmax(1), "terminal_prob": p_term, "terminal": p_term >= 0.5,
            "stage_reward": stage_reward, "terminal_reward": terminal_reward, "perceptual": perceptual,
        }  # fmt: skip
        return RewardOutput(reward=reward.astype(np.float64), stage=stage, extras=extras)

    def score_episode(self, observations: Any) -> RewardOutput:
        """Score one whole episode (``(T, ...)`` observations) from a fresh reset."""
        self.reset()
        out = self.score(observations)
        self.reset()
        return out

    # ------------------------------------------------------------------ offline prediction for evaluation
    def predict_frames(self, frames_obs: dict[str, np.ndarray], episodes: np.ndarray, base_features: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Per-frame raw probabilities of concatenated episodes (no filter): ``p_stage``, ``p_terminal``, ``features``."""
        feats = base_features if base_features is not None else self.feature.transform_sequence(frames_obs, episodes)
        if self.siamese is not None:
            idx = stack_indices(episodes, self.siamese.stack)
            p_term = np.concatenate([self.siamese.predict_proba(frames_obs["pixels"][idx[i : i + 256]])[:, 1] for i in range(0, len(idx), 256)])
            p_stage = self.stage_head.predict_proba(self._sel(feats, self.select_stage))
        else:
            p_stage, p_term = self._heads(feats, frames_obs)
        return {"p_stage": p_stage, "p_terminal": p_term, "features": self._sel(feats, self.select_stage)}

    def rewards_from_probabilities(self, p_stage: np.ndarray, p_term: np.ndarray, xs: np.ndarray, **options: Any) -> RewardOutput:
        """The reward of one episode's frames from their raw probabilities, with this model's options
        (or ``options`` overriding smoothing / monotone / hysteresis / weights)."""
        cfg = replace(self.config, **options) if options else self.config
        saved, self.config = self.config, cfg
        try:
            filt = StageFilter(self.num_stages, cfg.smoothing, cfg.monotone, cfg.hysteresis)
            return self._rewards(p_stage, p_term, xs, filt)
        finally:
            self.config = saved

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write one zip: ``model.json`` (config + metadata), ``arrays.safetensors``, ``*.skops``."""
        from safetensors.numpy import save as st_save

        if not self.fitted:
            raise RuntimeError("fit the model before saving it")
        if getattr(self, "_feature_external", False):
            raise RuntimeError("this model was fitted on features of a TCN trained elsewhere (feature_fitted=True); refit it normally to save it")
        fconf, farrays = self.feature.state()
        arrays: dict[str, np.ndarray] = {f"feature.{k}": v for k, v in farrays.items()}
        arrays["perceptual.mean"] = self.perceptual_mean
        arrays["perceptual.std"] = self.perceptual_std
        for which in ("stage", "terminal"):
            sel = getattr(self, f"select_{which}")
            if sel is not None:
                arrays.update(sel.to_arrays(f"select_{which}."))
        if self.siamese is not None:
            arrays.update({f"siamese.{k}": v for k, v in self.siamese.arrays().items()})
        doc = {
            "format": MODEL_FORMAT, "version": MODEL_VERSION, "config": self.config.to_json(), "meta": self.meta,
            "num_stages": self.num_stages, "feature": fconf, "terminal_constant": self.terminal_constant,
            "siamese": self.siamese.config() if self.siamese is not None else None,
        }  # fmt: skip
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        blob = st_save({k: np.ascontiguousarray(v) for k, v in arrays.items()})
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr("model.json", json.dumps(doc, indent=1))
            z.writestr("arrays.safetensors", blob)
            z.writestr("stage.skops", self.stage_head.to_bytes())
            if self.terminal_head is not None:
                z.writestr("terminal.skops", self.terminal_head.to_bytes())

    @classmethod
    def load(cls, path: str | Path) -> StageTerminalModel:
        """Read a model written by :meth:`save`; nothing in the file runs (JSON, safetensors, skops with a trust list)."""
        from safetensors.numpy import load as st_load

        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(
                f"no reward model at {path}; fit one with `stagegym rewards fit stage-terminal --data DATA.h5 --out {path}`."
            )
        try:
            with zipfile.ZipFile(path) as z:
                names = set(z.namelist())
                missing = {"model.json", "arrays.safetensors", "stage.skops"} - names
                if missing:
                    raise ModelFileError(f"{path} is a zip but not a stage-terminal model (missing {sorted(missing)}).")
                doc = json.loads(z.read("model.json"))
                arrays = st_load(z.read("arrays.safetensors"))
                stage_bytes = z.read("stage.skops")
                term_bytes = z.read("terminal.skops") if "terminal.skops" in names else None
        except zipfile.BadZipFile as exc:
            raise ModelFileError(f"{path} is not a stage-terminal model file (not a zip: corrupt or truncated); refit it.") from exc
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ModelFileError(f"{path}: model.json is corrupt ({exc}); refit the model.") from exc
        except ModelFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - zlib/safetensors errors of a damaged file
            raise ModelFileError(f"{path} is damaged ({type(exc).__name__}: {exc}); refit the model.") from exc
        if doc.get("format") != MODEL_FORMAT:
            raise ModelFileError(f"{path} holds a {doc.get('format')!r} model, not {MODEL_FORMAT!r}.")
        if int(doc.get("version", 0)) > MODEL_VERSION:
            raise ModelFileError(f"{path} was written by a newer stagegym (model version {doc['version']}); upgrade stagegym.")
        weights = doc.get("feature", {}).get("kwargs", {}).get("weights")
        if doc.get("feature", {}).get("name") == "cnn" and weights and not Path(weights).exists():
            raise ModelFileError(f"{path} uses CNN weights from {weights}, which is missing; restore that file or refit the model.")
        model = cls(StageTerminalConfig.from_json(doc["config"]))
        model.meta = doc["meta"]
        model.num_stages = int(doc["num_stages"])
        model.feature = feature_from_state(doc["feature"], {k.removeprefix("feature."): v for k, v in arrays.items() if k.startswith("feature.")})
        model.perceptual_mean = arrays["perceptual.mean"]
        model.perceptual_std = arrays["perceptual.std"]
        for which in ("stage", "terminal"):
            if f"select_{which}.kept" in arrays:
                setattr(model, f"select_{which}", ZScoreSelector.from_arrays(arrays, f"select_{which}."))
        model.stage_head = ClassifierHead.from_bytes(model.config.classifier, stage_bytes, model.num_stages, str(path))
        model.terminal_constant = doc.get("terminal_constant")
        if term_bytes is not None:
            model.terminal_head = ClassifierHead.from_bytes(model.config.terminal, term_bytes, 2, str(path))
        if doc.get("siamese") is not None:
            sconf = dict(doc["siamese"])
            sconf["weights"] = tuple(sconf["weights"])
            model.siamese = SiameseTerminal(**sconf)
            model.siamese.load_arrays({k.removeprefix("siamese."): v for k, v in arrays.items() if k.startswith("siamese.")})
        if model.terminal_head is None and model.siamese is None and model.terminal_constant is None:
            raise ModelFileError(f"{path} has no terminal classifier; refit the model.")
        model._reset_runtime()
        return model


def _rows_of(ds, positions: Sequence[int], rows: np.ndarray) -> np.ndarray:
    """The rows of ``rows`` (aligned with ``ds.frames()``) that belong to the episodes at ``positions``."""
    bounds = np.cumsum([0] + [ep.num_frames for ep in ds.episodes])
    if len(rows) != bounds[-1]:
        raise ValueError(f"base_features has {len(rows)} rows, the dataset {bounds[-1]} frames")
    return np.concatenate([rows[bounds[i] : bounds[i + 1]] for i in positions]) if len(positions) else rows[:0]


# ---------------------------------------------------------------------------------------------- env wrapper
class StageTerminalReward(LearnedReward):
    """The learned stage-terminal reward in ``reward``; the env's own in ``info["env_reward"]``.

    Adds ``info["reward_stage"]`` (predicted stage being worked on, ``0..S-1``), and
    ``info["reward_terminal_prob"]``, ``info["reward_stage_reward"]``, ... from the model's extras.
    It reads the observation only (pixels, and depth for the depth feature), so the env must be made
    with ``obs_mode="pixels"`` or ``"pixels+state"`` at the model's image size. The reset observation is
    scored too (its result goes to the reset ``info``), so the frame history and smoothing see every
    frame, as when the model was evaluated on recorded episodes.
    """

    def __init__(self, env: gym.Env, model: StageTerminalModel, *, check_env_id: bool = True) -> None:
        if not model.fitted:
            raise ValueError("StageTerminalReward needs a fitted model (fit it, or StageTerminalModel.load(path)).")
        space = env.observation_space
        keys: tuple[str, ...]
        if isinstance(space, gym.spaces.Dict):
            keys = tuple(space.spaces)
            pix = space.spaces.get("pixels")
        else:
            keys = ("pixels",) if len(space.shape or ()) == 3 else ()
            pix = space if keys else None
        if pix is None:
            raise ValueError(
                "the stage-terminal reward looks at camera images; make the env with obs_mode='pixels' or 'pixels+state'"
                f" (got observation space {space})."
            )
        need = set(model._obs_keys())
        if "depth" in need and "depth" not in keys:
            raise ValueError("this model's feature reads depth; make the env with depth=True (and obs_mode='pixels' or 'pixels+state').")
        h, w = pix.shape[:2]
        if model.meta and (h, w) != (model.meta["height"], model.meta["width"]):
            raise ValueError(
                f"the model was fitted on {model.meta['width']}x{model.meta['height']} frames, the env renders {w}x{h}; "
                f"make it with width={model.meta['width']}, height={model.meta['height']}."
            )
        spec = getattr(env.unwrapped, "spec", None) or env.spec
        env_id = getattr(spec, "id", None)
        if check_env_id and env_id is not None and model.meta.get("env_id") not in (None, env_id):
            raise ValueError(
                f"the model was fitted on {model.meta['env_id']} demonstrations, not {env_id}; fit one on this env's "
                "data, or pass check_env_id=False to use it anyway."
            )
        super().__init__(env, model)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.model.reset()
        out = self.model.score(_batch(obs))
        info = dict(info)
        info["reward_stage"] = int(out.stage[0])
        for key, value in out.extras.items():
            info[f"reward_{key}"] = np.asarray(value)[0]
        return obs, info


def make_stage_terminal(env: gym.Env, model_path: str | Path | None = None, **options: Any) -> gym.Env:
    """Entry point ``stage-terminal``: wrap ``env`` with the model at ``model_path``.

    ``options`` change how it scores (``w_stage``, ``w_terminal``, ``reward``, ``stage_reward``,
    ``terminal_reward``, ``smoothing``, ``monotone``, ``hysteresis``) and ``check_env_id``.
    """
    if model_path is None:
        raise ValueError(
            "the stage-terminal reward needs model_path=PATH of a fitted model; make one with "
            "`stagegym demos collect ENV --out demos.h5` then `stagegym rewards fit stage-terminal --data demos.h5 --out model.zip`."
        )
    check = bool(options.pop("check_env_id", True))
    model = StageTerminalModel.load(model_path)
    if options:
        model.set_options(**options)
    return StageTerminalReward(env, model, check_env_id=check)


# ---------------------------------------------------------------------------------------------- evaluation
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
    keys = model0._obs_keys()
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
            base_features=None if base_features is None else _rows_of(ds, train, base_features),
            feature_fitted=fold_features is not None,
        )
        fit_s = time.perf_counter() - t0
        test_ds = ds.select(test)
        tf = test_ds.frames(keys=keys)
        pred = model.predict_frames(tf.obs, tf.episode, None if base_features is None else _rows_of(ds, test, base_features))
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
        tr_pred = model.predict_frames(tr_frames.obs, tr_frames.episode, None if base_features is None else _rows_of(ds, train, base_features))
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
                fr = dataset.frames(keys=m._obs_keys())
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


__all__ = [
    "CLASSIFIERS",
    "ClassifierHead",
    "EvalReport",
    "FastForest",
    "FastKNN",
    "ModelFileError",
    "SiameseTerminal",
    "StageFilter",
    "StageTerminalConfig",
    "StageTerminalModel",
    "StageTerminalReward",
    "cross_validate",
    "episode_folds",
    "fold_trained_features",
    "make_stage_terminal",
    "paper_table",
    "plot_traces",
]

