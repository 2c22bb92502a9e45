"""Discriminative feature selection by per-class z-score (the paper's "selected deep features").

For each class c and feature i, with mean/std of the feature inside the class (mu_ci, s_ci) and in
all other classes (mu_~ci, s_~ci) on the training set::

    z_ci = |mu_ci - mu_~ci| / (s_ci + s_~ci + eps)

Each class ranks the features by z and keeps its top ``k``; the features kept are those in *every*
class's top ``k`` (the paper: top 200 per class of a VGG layer left 29 features). A feature that
separates one class but not the others is dropped, which keeps the descriptor short for KNN/SVM.
If the intersection has fewer than ``min_features`` features, ``k`` grows (doubling) until it does,
and the ``k`` used is recorded, so tiny datasets still yield a usable selection.
"""

from __future__ import annotations

import numpy as np


def zscores(features: np.ndarray, labels: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``(classes, z)`` with ``z[c, i]`` the z-score of feature ``i`` for class ``classes[c]`` (one vs rest)."""
    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels)
    classes = np.unique(y)
    z = np.zeros((len(classes), x.shape[1]))
    for c, label in enumerate(classes):
        inside, outside = x[y == label], x[y != label]
        if len(outside) == 0:  # one class only: nothing to separate from
            continue
        z[c] = np.abs(inside.mean(0) - outside.mean(0)) / (inside.std(0) + outside.std(0) + eps)
    return classes, z


class ZScoreSelector:
    """Keep the features in every class's top-``k`` z-scores; ``kept`` are their indices (sorted)."""

    def __init__(self, k: int = 200, min_features: int = 8) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = int(k)
        self.min_features = int(min_features)
        self.kept: np.ndarray | None = None
        self.k_used: int | None = None

    def fit(self, features: np.ndarray, labels: np.ndarray) -> ZScoreSelector:
        features = np.asarray(features)
        d = features.shape[1]
        classes, z = zscores(features, labels)
        if len(classes) < 2:
            raise ValueError(f"feature selection needs at least two classes in the labels, got {classes.tolist()}")
        order = np.argsort(-z, axis=1, kind="stable")
        k = min(self.k, d)
        while True:
            top = [set(order[c, :k].tolist()) for c in range(len(classes))]
            kept = set.intersection(*top)
            if len(kept) >= min(self.min_features, d) or k >= d:
                break
            k = min(2 * k, d)
        self.kept = np.array(sorted(kept), dtype=np.int64)
        self.k_used = int(k)
        return self

    def transform(self, features: np.ndarray) -> np.ndarray:
        if self.kept is None:
            raise RuntimeError("ZScoreSelector.transform before fit")
        return np.asarray(features)[:, self.kept]

    def fit_transform(self, features: np.ndarray, labels: np.ndarray) -> np.ndarray:
        return self.fit(features, labels).transform(features)

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        if self.kept is None:
            raise RuntimeError("ZScoreSelector is not fitted")
        return {f"{prefix}kept": self.kept, f"{prefix}k": np.array([self.k, self.min_features, self.k_used], dtype=np.int64)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str) -> ZScoreSelector:
        k, min_features, k_used = (int(v) for v in arrays[f"{prefix}k"])
        sel = cls(k, min_features)
        sel.kept = np.asarray(arrays[f"{prefix}kept"], dtype=np.int64)
        sel.k_used = k_used
        return sel
