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

The package, by job: :mod:`.config` (what defines a model), :mod:`.heads` (scikit-learn classifiers),
:mod:`.siamese` (the Siamese terminal net), :mod:`.filter` (smoothing and stage order as a pure function
of the reward state), :mod:`.model` (:class:`StageTerminalModel`), :mod:`.files` (model files),
:mod:`.plugin` (the ``stage-terminal`` entry point), :mod:`.evaluate` (cross-validation, tables, plots).
"""

from stagegym.wrappers.stage_terminal.config import CLASSIFIERS, MODEL_FORMAT, MODEL_VERSION, TERMINALS, ModelFileError, StageTerminalConfig
from stagegym.wrappers.stage_terminal.evaluate import (
    EvalReport,
    FoldResult,
    cross_validate,
    episode_folds,
    fold_trained_features,
    paper_table,
    plot_traces,
)
from stagegym.wrappers.stage_terminal.filter import StageFilter
from stagegym.wrappers.stage_terminal.heads import ClassifierHead, FastForest, FastKNN
from stagegym.wrappers.stage_terminal.model import StageTerminalModel
from stagegym.wrappers.stage_terminal.plugin import make_stage_terminal, plugin
from stagegym.wrappers.stage_terminal.siamese import SiameseTerminal

__all__ = [
    "CLASSIFIERS",
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "TERMINALS",
    "ClassifierHead",
    "EvalReport",
    "FastForest",
    "FastKNN",
    "FoldResult",
    "ModelFileError",
    "SiameseTerminal",
    "StageFilter",
    "StageTerminalConfig",
    "StageTerminalModel",
    "cross_validate",
    "episode_folds",
    "fold_trained_features",
    "make_stage_terminal",
    "paper_table",
    "plot_traces",
    "plugin",
]
