"""What defines a BODA model: :class:`BODAConfig` (stored in the model file as JSON), the variants, the
file format constants and the roles of the experts' mistake modes."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from stagegym.wrappers.model_file import ModelFileError  # noqa: F401  (the one error of every model file)

MODEL_FORMAT = "stagegym-boda"
MODEL_VERSION = 1
#: ``boda``: both modules judge; ``boda-A``: the action module alone (no environment-change module);
#: ``boda-B``: the environment-change module alone (no action module), as the paper's Table II names them
VARIANTS = {"boda": ("action", "change"), "boda-A": ("action",), "boda-B": ("change",)}
REWARD_FORMS = ("potential", "log")

#: What each built-in mistake mode shows, for the module that must reject it. ``"action"``: the right
#: action without the outcome (the action module sees a match, the environment-change module must say
#: no); ``"outcome"``: the outcome reached the wrong way (the change module sees a match, the action
#: module must say no). A mistake mode not listed here is a negative for both modules.
MISTAKE_ROLES: dict[str, str] = {
    "slip": "action",  # Tetris: the jaws do not close; the arm goes through the motions with an empty hand
    "short": "action",  # Push a Ball: the push motion stops 6 cm short; the ball is not on the target
    "let_go": "action",  # Kit Assembly: the drag motion made with an empty hand
    "knock": "outcome",  # Push a Ball: the ball struck and left to roll; the tool is not behind it
    "drop": "outcome",  # Tetris / Kit: the object dropped from 6 cm instead of being set down
}


@dataclass
class BODAConfig:
    """Everything that defines a BODA reward model (``stagegym rewards fit boda`` makes one flag per field).

    Attributes:
        variant: ``boda``, ``boda-A`` or ``boda-B`` (:data:`VARIANTS`); a fitted model holds both
            modules, so the variant is a run-time choice too (the ``boda-A`` / ``boda-B`` plugins).
        alpha: the stage classifier threshold: BODA is asked once ``C_s`` reaches it.
        reward: ``potential`` (default, for agents and planners): ``gamma * Phi' - Phi`` with
            ``Phi = (stages passed + C_s) / S`` (``C_s`` counts 0 while resetting); ``log``: the paper's
            ``log C_s`` per step plus ``bonus`` when BODA passes a stage.
        gamma: discount of the potential form. bonus: the ``log`` form's reward for a passed stage.
        spans: instruction-image extractions per demonstration (the paper's "several time spans").
        jitter: largest shift of a jittered extraction, as a fraction of the stage's length.
        dim: embedding size of both Siamese networks.
        margin: contrastive margin (unit embeddings, distances in [0, 2]).
        crop_top: the environment-change module sees rows ``crop_top * H`` to ``H`` only: the desk
            below the back wall (see the package docstring for why a crop and not a mask).
        grip: the environment-change module also reads the gripper's state terms (the env's
            ``grip_terms``: on the ABB tasks the jaw opening and the jaw target relative to it) at the
            stage's start and end, so what the hand holds is part of the outcome it judges: a grasp that
            closed on nothing and one that caught the object look alike at 64x64 but not to the gripper.
            Off by default (the paper's modules read images only); the model then needs
            ``obs_mode="pixels+state"``.
        proprio: the stage classifiers ``C_s`` (the per-step reward and when BODA is asked) also read the
            arm's own state terms (the env's ``proprio_dim`` leading ones), as the stage-terminal
            reward's state head does. Off by default (the paper's are image classifiers); needs
            ``obs_mode="pixels+state"``.
        classifier_steps, action_steps, change_steps: optimiser steps of each network; batch, lr.
        calibration: share of each episode kind kept out of training to calibrate the two modules'
            thresholds on (0: calibrate on the training episodes).
        stage_thresholds: the environment-change module gets one threshold per stage, each calibrated on
            that stage's calibration queries (a stage without both kinds of them keeps the pooled one),
            instead of one for all stages. Off by default. With ``grip`` it lifts Tetris's judgement at
            50 demonstrations from F1 91.9 to 97.7 (``benchmarks/boda/README.md``): the comparator's
            probabilities sit at different heights per stage, and one threshold for all let `catch`
            pass jaws that closed short of the block.
        classifier_target: what ``C_s`` learns: ``progress`` (default): the progress through stage ``s``,
            0 at its start to 1 at its end (and after), a soft label for an unweighted BCE, so that the
            planner's reward rises as the robot nears the stage end (how often ``C_s`` reaches alpha at the
            true stage ends of held-out experts, with these settings and with the earlier 600 weighted steps:
            ``benchmarks/boda/planner_trace_*.md``); ``done``: the simulator's binary stage record (positives weighted up)
            (flat until the very end: CEM planning on Push a Ball got ``C_0`` no higher than 0.26 in 200 steps,
            against 0.97 with progress targets).
        classifier_kinds: episode kinds the stage classifiers learn from (experts and random, not the
            mistake modes: those are BODA's job, and a classifier that rejects them too hides it).
        mistake_roles: overrides of :data:`MISTAKE_ROLES`, ``{mode: "action" | "outcome" | "none"}``.
        max_seconds: stop each network's training after this long (None: no limit).
        threads: torch threads while fitting and scoring (None: the process default).
        seed: every random choice of fitting.
    """

    variant: str = "boda"
    alpha: float = 0.9
    reward: str = "potential"
    gamma: float = 0.99
    bonus: float = 1.0
    spans: int = 3
    jitter: float = 0.15
    dim: int = 32
    margin: float = 1.0
    crop_top: float = 0.3
    grip: bool = False
    proprio: bool = False
    classifier_steps: int = 2000
    action_steps: int = 500
    change_steps: int = 600
    calibration: float = 0.25
    stage_thresholds: bool = False
    classifier_target: str = "progress"
    batch: int = 64
    lr: float = 2e-3
    classifier_kinds: list[str] = field(default_factory=lambda: ["expert", "random"])
    mistake_roles: dict[str, str] = field(default_factory=dict)
    max_seconds: float | None = 120.0
    threads: int | None = None
    seed: int = 0

    #: options that change how a fitted model scores, not what it learned (plugin kwargs)
    RUNTIME = ("variant", "alpha", "reward", "gamma", "bonus", "threads")

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"BODAConfig.variant={self.variant!r} must be one of {sorted(VARIANTS)}.")
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"BODAConfig.alpha={self.alpha!r} must be in (0, 1) (a classifier threshold).")
        if self.reward not in REWARD_FORMS:
            raise ValueError(f"BODAConfig.reward={self.reward!r} must be one of {REWARD_FORMS}.")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"BODAConfig.gamma={self.gamma!r} must be in (0, 1].")
        if self.spans < 1 or not 0.0 <= self.jitter < 1.0:
            raise ValueError(f"BODAConfig needs spans >= 1 and jitter in [0, 1); got {self.spans}, {self.jitter}.")
        if not 0.0 <= self.crop_top < 0.9:
            raise ValueError(f"BODAConfig.crop_top={self.crop_top!r} must be in [0, 0.9) (a fraction of the image height).")
        for name in ("dim", "classifier_steps", "action_steps", "change_steps", "batch"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"BODAConfig.{name} must be >= 1; got {getattr(self, name)!r}.")
        if self.classifier_target not in ("progress", "done"):
            raise ValueError(f"BODAConfig.classifier_target={self.classifier_target!r} must be 'progress' or 'done'.")
        if not 0.0 <= self.calibration < 1.0:
            raise ValueError(f"BODAConfig.calibration={self.calibration!r} must be in [0, 1).")
        if not self.lr > 0 or not self.margin > 0:
            raise ValueError(f"BODAConfig needs lr > 0 and margin > 0; got {self.lr}, {self.margin}.")
        bad = {k: v for k, v in self.mistake_roles.items() if v not in ("action", "outcome", "none")}
        if bad:
            raise ValueError(f"BODAConfig.mistake_roles {bad}: each role must be 'action', 'outcome' or 'none'.")

    def role(self, mistake: str) -> str:
        """What mistake mode ``mistake`` shows (``action``, ``outcome``, or ``none``: negative for both)."""
        return self.mistake_roles.get(mistake, MISTAKE_ROLES.get(mistake, "none"))

    @property
    def modules(self) -> tuple[str, ...]:
        return VARIANTS[self.variant]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)
