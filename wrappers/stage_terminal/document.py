"""What ``model.json`` of a stage-terminal model file holds, as dataclasses checked field by field.

:func:`read_document` turns the file's JSON into a :class:`ModelDocument` with
:func:`stagegym.wrappers.model_file.from_json`, so a field of the wrong type (a config that is a list,
a version that is a string, a missing ``meta``) is a :class:`ModelFileError` naming the field. Feature
names are checked against the registered features *before* anything is built from them: a name like
``os:system`` would otherwise be imported and called. A model file is self-contained: a feature option
that names a file (the CNN's ``weights``) is refused, since that file is not in the zip.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stagegym.wrappers.model_file import FittedOn, ModelFileError, from_json, read_model_zip
from stagegym.wrappers.stage_terminal.config import MODEL_FORMAT, MODEL_VERSION, StageTerminalConfig

#: members of a model file besides model.json
REQUIRED_MEMBERS = ("arrays.safetensors", "stage.skops")
OPTIONAL_MEMBERS = ("terminal.skops", "progress.skops", "proprio_stage.skops")
#: more stages than this is not a task stagegym knows (the paper's tasks have 3 to 5)
MAX_STAGES = 64


def refit_hint(path: str | Path) -> str:
    return f"fit one with `stagegym rewards fit stage-terminal --data DATA.h5 --out {path}`"


def check_feature(name: str, kwargs: dict[str, Any], where: str) -> None:
    """Refuse a feature a model file names that is not a registered one (no import of a named module),
    or whose options name a file outside the model file."""
    from stagegym.wrappers.features import available_features, feature_class

    known = available_features()
    if name not in known:
        raise ValueError(
            f"{where} names the feature {name!r}, which is not a registered feature ({', '.join(known)}); a model file "
            "names features by their registered name and never imports code"
        )
    outside = {k: kwargs[k] for k in feature_class(name).file_kwargs if kwargs.get(k) is not None}
    if outside:
        raise ValueError(
            f"{where} points the {name} feature at files outside the model file ({outside}); a model file must be "
            "self-contained: refit with the bundled weights (no weights option)"
        )


@dataclass
class StageTerminalFittedOn(FittedOn):
    """What the demonstrations were recorded from (:class:`FittedOn`) and their task's stages."""

    stage_names: list[str]
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    #: seed ranges of the training episodes (evaluation refuses them)
    train_seeds: list[list[int]] | None = None
    #: leading state terms (the robot's own) appended to the features; 0: none
    proprio_dim: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.proprio_dim <= 256:
            raise ValueError(f"proprio_dim must be 0 to 256 state terms, got {self.proprio_dim}")
        if not 1 <= len(self.stage_names) <= MAX_STAGES:
            raise ValueError(f"stage_names must list 1 to {MAX_STAGES} stages, got {len(self.stage_names)}")


@dataclass
class FeatureEntry:
    name: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_feature(self.name, self.kwargs, "feature")


@dataclass
class SiameseEntry:
    """The Siamese terminal network's settings (:meth:`SiameseTerminal.config`); bounded, since the
    network is built from them before its weights are checked against them."""

    stack: int
    size: int
    dim: int
    steps: int
    batch: int
    lr: float
    margin: float
    weights: tuple[float, float]
    seed: int

    def __post_init__(self) -> None:
        if not (1 <= self.stack <= 32 and 16 <= self.size <= 512 and 2 <= self.dim <= 4096 and self.steps >= 0 and self.batch >= 1):
            raise ValueError(
                f"siamese settings out of range: stack={self.stack} (1-32), size={self.size} (16-512), dim={self.dim} (2-4096), "
                f"steps={self.steps} (>= 0), batch={self.batch} (>= 1)"
            )


@dataclass
class ModelDocument:
    """``model.json``: the format tag and version, the fitting config, what the model was fitted on, its
    stage count, feature and terminal settings. ``config`` is checked after the feature names in it."""

    format: str
    version: int
    config: dict[str, Any]
    meta: StageTerminalFittedOn
    num_stages: int
    feature: FeatureEntry
    terminal_constant: float | None = None
    siamese: SiameseEntry | None = None

    def __post_init__(self) -> None:
        if self.num_stages != len(self.meta.stage_names):
            raise ValueError(f"num_stages is {self.num_stages} but meta.stage_names lists {len(self.meta.stage_names)} stages")
        if self.terminal_constant is not None and self.terminal_constant not in (0.0, 1.0):
            raise ValueError(f"terminal_constant must be 0 or 1 (every training frame was, or was not, terminal), got {self.terminal_constant}")

    def fitting_config(self, where: str) -> StageTerminalConfig:
        """The checked :class:`StageTerminalConfig`, whose feature must be the feature entry's."""
        config = config_from_json(self.config, f"{where}.config")
        if config.feature != self.feature.name:
            raise ModelFileError(f"{where}: config.feature is {config.feature!r} but the feature entry is {self.feature.name!r}.")
        return config


def config_from_json(data: Any, where: str) -> StageTerminalConfig:
    """A :class:`StageTerminalConfig` from a model file's JSON: its feature name and options checked
    (:func:`check_feature`) before the config builds the feature, then every field's type."""
    if not isinstance(data, dict):
        raise ModelFileError(f"{where} must be an object, got {type(data).__name__} {data!r:.80}.")
    name, kwargs = data.get("feature", "hog"), data.get("feature_kwargs", {})
    if not isinstance(name, str) or not isinstance(kwargs, dict):
        raise ModelFileError(f"{where}: feature must be a string and feature_kwargs an object, got {name!r:.80}, {kwargs!r:.80}.")
    try:
        check_feature(name, kwargs, where)
    except ValueError as exc:
        raise ModelFileError(str(exc)) from exc
    return from_json(StageTerminalConfig, data, where)


def read_model(path: str | Path, members: tuple[str, ...]) -> tuple[ModelDocument, StageTerminalConfig, dict[str, bytes]]:
    """The checked document and config of the model file at ``path`` and the raw bytes of ``members``."""
    zipped = read_model_zip(
        path, fmt=MODEL_FORMAT, version=MODEL_VERSION, required=REQUIRED_MEMBERS, optional=OPTIONAL_MEMBERS, read=members, refit=refit_hint(path)
    )
    where = f"{path}: model.json"
    doc = from_json(ModelDocument, zipped.document, where)
    return doc, doc.fitting_config(where), zipped.members


def read_document(path: str | Path) -> ModelDocument:
    """``model.json`` alone, checked: what a caller needs without decompressing the estimators."""
    return read_model(path, ())[0]


__all__ = ["FeatureEntry", "ModelDocument", "SiameseEntry", "StageTerminalFittedOn", "check_feature", "config_from_json", "read_document", "read_model"]
