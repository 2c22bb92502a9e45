"""The scikit-learn stage and terminal classifiers, with fast numpy scoring paths for one frame per step
and loading from skops bytes with a trust list."""

from __future__ import annotations

import contextlib

import numpy as np

from stagegym.wrappers.stage_terminal.config import CLASSIFIERS, TRUSTED_SKLEARN_TYPES, ModelFileError, StageTerminalConfig

_CONTROLLER = None


def blas_limit(threads: int | None):
    """A context limiting BLAS threads (threadpoolctl; ~8 us per use with a cached controller)."""
    global _CONTROLLER
    if threads is None:
        return contextlib.nullcontext()
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=int(threads), user_api="blas")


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
    """A fitted random forest (a classifier, or a one-output regressor with ``regression=True``) as flat arrays, traversed for all trees at once in numpy.

    scikit-learn's ``predict_proba`` costs ~6 ms for one sample with 100 trees (a joblib dispatch and
    a call per tree), twice a pixel env step; this costs ~0.1 ms and returns the same probabilities
    (the tests check equality). Leaves get threshold +inf and themselves as left child, so every
    tree can take the same number of steps; the loop stops once all samples sit in leaves.
    """

    def __init__(self, forest, n_classes: int, *, regression: bool = False) -> None:
        feats, thr, children, values, roots = [], [], [], [], []
        offset = 0
        # a one-output regression forest: each leaf holds its mean target, averaged over trees as is
        classes = np.zeros(1, dtype=np.int64) if regression else np.asarray(forest.classes_).astype(np.int64)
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
            if not regression:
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
        est = load_trusted(data, where, "classifier", _EXPECTED_TYPES[kind], "classes_")
        return cls(kind, est, n_classes)


#: what a saved progress regressor of each classifier kind must be (outer type, final estimator)
_EXPECTED_REGRESSORS = {"knn": ("Pipeline", "KNeighborsRegressor"), "svm": ("Pipeline", "SVR"), "rf": ("RandomForestRegressor", "RandomForestRegressor")}


class ProgressHead:
    """Within-stage progress in [0, 1] regressed from the stage features, by an estimator of the stage
    classifier's kind (KNN / SVR / random forest): what fills the potential between stage steps.

    Random forests score through :class:`FastForest` (a one-output regression forest is a forest whose
    leaves hold one value), the others through scikit-learn.
    """

    def __init__(self, kind: str, estimator) -> None:
        self.kind = kind
        self.estimator = estimator
        self._fast = None
        if kind == "rf":
            self._fast = FastForest(estimator, 1, regression=True)

    @classmethod
    def fit(cls, kind: str, x: np.ndarray, y: np.ndarray, cfg: StageTerminalConfig) -> ProgressHead:
        from sklearn.ensemble import RandomForestRegressor
        from sklearn.neighbors import KNeighborsRegressor
        from sklearn.pipeline import Pipeline
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVR

        if kind == "knn":
            est = Pipeline([("scale", StandardScaler()), ("reg", KNeighborsRegressor(n_neighbors=min(cfg.knn_neighbors, len(x)), algorithm="brute"))])
        elif kind == "svm":
            est = Pipeline([("scale", StandardScaler()), ("reg", SVR(C=1.0, kernel="rbf", gamma="scale", epsilon=0.05))])
        elif kind == "rf":
            est = RandomForestRegressor(n_estimators=cfg.rf_trees, max_depth=cfg.rf_max_depth, n_jobs=1, random_state=cfg.seed)
        else:
            raise ValueError(f"unknown classifier {kind!r}; choose one of {CLASSIFIERS}")
        est.fit(x, y)
        return cls(kind, est)

    def predict(self, x: np.ndarray) -> np.ndarray:
        if len(x) == 0:
            return np.zeros(0)
        if self._fast is not None:
            out = self._fast.predict_proba(x)[:, 0]
        else:
            out = np.asarray(self.estimator.predict(x), dtype=np.float64)
        return np.clip(out, 0.0, 1.0)

    def to_bytes(self) -> bytes:
        import skops.io as sio

        return sio.dumps(self.estimator)

    @classmethod
    def from_bytes(cls, kind: str, data: bytes, where: str) -> ProgressHead:
        return cls(kind, load_trusted(data, where, "progress regressor", _EXPECTED_REGRESSORS[kind], "n_features_in_"))


def load_trusted(data: bytes, where: str, what: str, expected: tuple[str, str], fitted_attr: str):
    """A skops-serialised estimator, refused unless every type in it is trusted and it is a fitted
    ``expected = (outer type, final estimator)`` (``fitted_attr`` set on the final step)."""
    import skops.io as sio

    try:
        untrusted = sio.get_untrusted_types(data=data)
    except Exception as exc:  # noqa: BLE001 - skops raises zip/json errors for a corrupt entry
        raise ModelFileError(f"{where}: the {what} entry is corrupt ({type(exc).__name__}: {exc}).") from exc
    unknown = sorted(set(untrusted) - set(TRUSTED_SKLEARN_TYPES))
    if unknown:
        raise ModelFileError(
            f"{where}: the {what} contains types outside the trusted list ({unknown}); refusing to load it. "
            "Refit the model with `stagegym rewards fit` rather than loading a file of unknown origin."
        )
    est = sio.loads(data, trusted=list(untrusted))
    outer, final = expected
    last = est.steps[-1][1] if type(est).__name__ == "Pipeline" else est
    if type(est).__name__ != outer or type(last).__name__ != final or not hasattr(last, fitted_attr):
        raise ModelFileError(f"{where}: the {what} entry holds a fitted {type(est).__name__}, expected a fitted {outer}.")
    return est

