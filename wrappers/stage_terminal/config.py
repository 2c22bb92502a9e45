"""What defines a stage-terminal model: :class:`StageTerminalConfig` (stored in the model file as JSON),
the model file's format constants and :class:`ModelFileError`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from stagegym.wrappers.features import make_feature
from stagegym.wrappers.stage_terminal.filter import check_hmm
from stagegym.wrappers.model_file import ModelFileError  # the one error of every model file, re-exported here

MODEL_FORMAT = "stagegym-stage-terminal"
MODEL_VERSION = 1
CLASSIFIERS = ("knn", "svm", "rf")
#: how a fitted model turns its estimates into a reward (see StageTerminalConfig.reward)
REWARD_FORMS = ("potential", "cumulative", "perceptual")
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


@dataclass
class StageTerminalConfig:
    """Everything that defines a stage-terminal reward model (stored in its file as JSON).

    Attributes:
        feature: ``hog``, ``depth``, ``cnn`` or ``tcn``; ``feature_kwargs`` its options.
        classifier: stage classifier, ``knn``, ``svm`` (one-vs-one, RBF) or ``rf``.
        terminal: terminal classifier, one of those or ``siamese``; None: same as ``classifier``.
        select_k: per-class top-k z-score selection (None: the feature's default, 0: off).
        w_stage, w_terminal: weights of the cumulative reward.
        reward: ``potential`` (the default, for agents): ``r = gamma * Phi(o') - Phi(o)`` with
            ``Phi = (stage value + within-stage progress + terminal) / (num_stages + 1)`` in [0, 1], so an
            episode's return telescopes to its progress gained, minus ``(1 - gamma)`` per step of
            lingering: a failing episode that runs to the time limit cannot out-earn one that finishes.
            ``cumulative``: the paper's ``w_stage * stage + w_terminal * terminal`` paid every step (its
            figures; a long failing episode collects more of it than a short successful one).
            ``perceptual``: the stage-distance reward.
        gamma: discount of the potential form (match the agent's; SB3's default is 0.99).
        progress_head: fit a within-stage progress regressor (``0`` at a stage's first frame, ``1`` at
            its end, on expert episodes) of the classifier's kind; it fills ``Phi`` between stage steps.
        proprio: append the robot's own state terms (joints, gripper, tool: the env's ``proprio_dim``
            leading terms of the state observation) to the visual features. Off in the paper's visual
            reward; on, it resolves what one frame cannot show (an arm back at its start pose after a
            failed push looks like one that has not begun). Needs ``obs_mode="pixels+state"``.
        proprio_head: with ``proprio``, the stage probabilities are the normalised geometric mean of two
            stage classifiers of the ``classifier`` kind, one on the visual features alone and one on the
            robot's state terms alone, instead of one classifier on both side by side (the other heads
            still read both). On Kit Assembly's held-out seeds, HOG + SVM went from 74.7 % stage accuracy
            with one classifier to 86.5 % with two (benchmarks/reward_quality_kit.md). False (the default):
            one classifier.
        stage_reward: ``expected`` or ``hard``; terminal_reward: ``hard`` or ``prob``.
        smoothing: window (frames) of the moving average of stage probabilities (1: none).
        monotone, hysteresis: stage-order logic (see the module docstring).
        hmm_advance, hmm_floor: the stage-order filter (:class:`~stagegym.wrappers.stage_terminal.filter.StageFilter`):
            with ``hmm_advance`` a probability in (0, 1) the stage estimate is the forward posterior of a
            left-to-right chain over the stages (start in stage 0, move on by one with that chance per
            frame, never back), fed the classifier's probabilities mixed with ``hmm_floor`` of uniform;
            None (the default): the classifier's probabilities as they are.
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
    reward: str = "potential"
    gamma: float = 0.99
    progress_head: bool = True
    proprio: bool = False
    proprio_head: bool = False
    stage_reward: str = "expected"
    terminal_reward: str = "hard"
    smoothing: int = 1
    monotone: bool = False
    hysteresis: int = 3
    hmm_advance: float | None = None
    hmm_floor: float = 0.01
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
    RUNTIME = ("w_stage", "w_terminal", "reward", "gamma", "stage_reward", "terminal_reward", "smoothing", "monotone", "hysteresis", "hmm_advance", "hmm_floor", "blas_threads")

    def __post_init__(self) -> None:
        if self.classifier not in CLASSIFIERS:
            raise ValueError(f"classifier={self.classifier!r} is not one of {CLASSIFIERS}")
        if self.terminal is None:
            self.terminal = self.classifier
        if self.terminal not in TERMINALS:
            raise ValueError(f"terminal={self.terminal!r} is not one of {TERMINALS}")
        if self.reward not in REWARD_FORMS:
            raise ValueError(f"reward={self.reward!r} must be one of {REWARD_FORMS}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma={self.gamma!r} must be in (0, 1]")
        if self.stage_reward not in ("expected", "hard"):
            raise ValueError(f"stage_reward={self.stage_reward!r} must be 'expected' or 'hard'")
        if self.terminal_reward not in ("hard", "prob"):
            raise ValueError(f"terminal_reward={self.terminal_reward!r} must be 'hard' or 'prob'")
        if self.smoothing < 1 or self.hysteresis < 1:
            raise ValueError(f"smoothing and hysteresis must be >= 1, got {self.smoothing}, {self.hysteresis}")
        check_hmm(self.hmm_advance, self.hmm_floor)
        if not isinstance(self.proprio_head, bool):
            raise ValueError(f"proprio_head={self.proprio_head!r} must be True or False")
        if self.proprio_head and not self.proprio:
            raise ValueError("proprio_head=True fits a stage classifier on the robot's state terms; it needs proprio=True")
        if self.select_k is None:
            self.select_k = DEFAULT_SELECT_K.get(self.feature)
        if self.select_k == 0:
            self.select_k = None
        make_feature(self.feature, **self.feature_kwargs)  # validates the name and kwargs early

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: Any, where: str = "config") -> StageTerminalConfig:
        """A config read from a model file: the feature name checked against the registered features
        before anything is built from it, every field's type checked (a ModelFileError naming the field)."""
        from stagegym.wrappers.stage_terminal.document import config_from_json

        return config_from_json(data, where)
