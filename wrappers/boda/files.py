"""BODA model files: one zip of ``model.json`` (settings, thresholds, what it was fitted on) and
``arrays.safetensors`` (the three networks' weights and the instruction embeddings), read by the shared
model-file reader (size caps, strict JSON, :mod:`stagegym.wrappers.model_file`). Nothing in a file can
run code: the document is checked field by field, and every tensor is loaded strictly into networks
built from the document's settings, so a missing, extra or misshapen tensor is a clear error."""

from __future__ import annotations

import json
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from stagegym.wrappers.boda.config import MODEL_FORMAT, MODEL_VERSION, BODAConfig
from stagegym.wrappers.boda.modules import ActionModule, ChangeModule, StageClassifiers
from stagegym.wrappers.boda.nets import ActionNet, ChangeNet, StageNet, load_weights, weights
from stagegym.wrappers.model_file import FittedOn, ModelFileError, from_json, read_model_zip, safetensors_arrays

if TYPE_CHECKING:
    from stagegym.wrappers.boda.model import BODAReward

REFIT = "fit a new one with `stagegym rewards fit boda --data DEMOS.h5 --out boda.zip`"
PREFIXES = ("classifiers.", "action.", "change.")


@dataclass
class BODADocument:
    """``model.json`` of a BODA file."""

    format: str
    version: int
    config: BODAConfig
    fitted_on: FittedOn
    stage_names: list[str]
    train_seeds: list[list[int]]
    action_threshold: float
    change_threshold: float
    crop_top_row: int
    instruction_sets: int
    #: the state terms the change module reads (``config.grip``); files written before the option hold none
    grip_terms: list[int] = field(default_factory=list)
    #: the arm's leading state terms the stage classifiers read (``config.proprio``); 0 for files before the option
    proprio_dim: int = 0
    #: the change module's threshold per stage (``config.stage_thresholds``); empty for files before the option
    change_stage_thresholds: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not 1 <= len(self.stage_names) <= 64:
            raise ValueError(f"stage_names must list 1 to 64 stages, got {len(self.stage_names)}")
        if not 0 <= self.crop_top_row < self.fitted_on.height:
            raise ValueError(f"crop_top_row={self.crop_top_row} is outside the {self.fitted_on.height}-row image")
        if self.instruction_sets < 1:
            raise ValueError(f"instruction_sets must be >= 1, got {self.instruction_sets}")
        if not all(np.isfinite([self.action_threshold, self.change_threshold])):
            raise ValueError("the thresholds must be finite")
        if bool(self.grip_terms) != bool(self.config.grip) or not all(0 <= t < 4096 for t in self.grip_terms):
            raise ValueError(f"grip_terms={self.grip_terms} do not fit config.grip={self.config.grip} (state terms 0-4095, some iff grip)")
        per_stage = self.change_stage_thresholds
        if bool(per_stage) != bool(self.config.stage_thresholds) or (per_stage and len(per_stage) != len(self.stage_names)):
            raise ValueError(f"change_stage_thresholds ({len(per_stage)}) do not fit config.stage_thresholds={self.config.stage_thresholds} "
                             f"(one per stage, {len(self.stage_names)}, iff stage_thresholds)")  # fmt: skip
        if not np.isfinite(np.asarray(per_stage, dtype=np.float64)).all():
            raise ValueError("the thresholds must be finite")
        if (self.proprio_dim > 0) != bool(self.config.proprio) or not 0 <= self.proprio_dim <= 256:
            raise ValueError(f"proprio_dim={self.proprio_dim} does not fit config.proprio={self.config.proprio} (0 to 256, > 0 iff proprio)")


def save_model(model: BODAReward, path: str | Path) -> None:
    """Write the fitted ``model`` to ``path``."""
    from safetensors.numpy import save as st_save

    classifiers, action, change, fitted = model._fitted()  # noqa: SLF001 - the model's own file writer
    doc = BODADocument(
        MODEL_FORMAT, MODEL_VERSION, model.config, fitted, list(model.stage_names), model.seeds,
        float(action.threshold), float(change.threshold), int(change.top), int(action.prototypes.shape[0]), list(model.grip_terms),
        int(model.proprio_dim), [] if change.stage_threshold is None else [float(t) for t in change.stage_threshold],
    )  # fmt: skip
    arrays = {
        **weights(classifiers.net, "classifiers."), **weights(action.net, "action."), **weights(change.net, "change."),
        "action_prototypes": action.prototypes, "change_prototypes": change.prototypes,
    }  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = st_save({k: np.ascontiguousarray(v) for k, v in arrays.items()})
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("model.json", json.dumps(asdict(doc), indent=1))
        z.writestr("arrays.safetensors", blob)


def _read(path: Path, members: tuple[str, ...]):
    return read_model_zip(path, fmt=MODEL_FORMAT, version=MODEL_VERSION, required=("arrays.safetensors",), read=members, refit=REFIT)


def read_document(path: str | Path) -> BODADocument:
    """The checked ``model.json`` of the BODA file at ``path``, without decompressing the tensors."""
    path = Path(path)
    return from_json(BODADocument, _read(path, ()).document, f"{path}: model.json")


def load_model(cls: type[BODAReward], path: str | Path) -> BODAReward:
    """Read a file written by :func:`save_model`; anything else is a ModelFileError saying what to do."""
    path = Path(path)
    doc = read_document(path)
    raw = _read(path, ("arrays.safetensors",)).members["arrays.safetensors"]
    arrays = safetensors_arrays(raw, str(path), REFIT)

    def bad(what: str) -> ModelFileError:
        return ModelFileError(f"{path}: {what}; {REFIT}.")

    unknown = sorted(k for k in arrays if not k.startswith(PREFIXES) and k not in ("action_prototypes", "change_prototypes"))
    if unknown:
        raise bad(f"arrays.safetensors holds arrays no BODA model has ({unknown[:5]})")
    if not all(np.issubdtype(v.dtype, np.floating) and np.isfinite(v).all() for v in arrays.values()):
        raise bad("the weights are not all finite floats")
    cfg, s, m = doc.config, len(doc.stage_names), doc.instruction_sets
    nets = {"classifiers.": StageNet(s, doc.proprio_dim), "action.": ActionNet(cfg.dim), "change.": ChangeNet(cfg.dim, len(doc.grip_terms))}
    for prefix, net in nets.items():
        try:
            load_weights(net, arrays, prefix)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # torch: RuntimeError for a missing or misshapen tensor
            raise bad(f"the {prefix.rstrip('.')} network's weights do not fit the settings in model.json ({type(exc).__name__}: {str(exc)[:300]})") from exc
    for key in ("action_prototypes", "change_prototypes"):
        arr = arrays.get(key)
        if arr is None or arr.shape != (m, s, cfg.dim) or arr.dtype != np.float32:
            raise bad(f"{key} must be float32 of shape (instruction sets, stages, dim) = ({m}, {s}, {cfg.dim}), got {None if arr is None else (arr.dtype, arr.shape)}")
    model = cls(doc.config)
    model.classifiers = StageClassifiers(nets["classifiers."])
    model.action = ActionModule(nets["action."], arrays["action_prototypes"], doc.action_threshold)
    per_stage = np.asarray(doc.change_stage_thresholds, dtype=np.float64) if doc.change_stage_thresholds else None
    model.change = ChangeModule(nets["change."], arrays["change_prototypes"], doc.change_threshold, doc.crop_top_row, per_stage)
    model.fitted_on, model.stage_names, model.seeds = doc.fitted_on, list(doc.stage_names), doc.train_seeds
    model.grip_terms, model.proprio_dim = list(doc.grip_terms), int(doc.proprio_dim)
    return model
