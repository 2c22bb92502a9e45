"""Teleop-replay model files: one zip of ``model.json`` (settings, what it was fitted on) and
``arrays.safetensors`` (the DCAE's and TDNN's weights, the row statistics, the progress reference), read by
the shared model-file reader (size caps, strict JSON, :mod:`stagegym.wrappers.model_file`). Nothing in a
file runs code: the document is checked field by field, the networks are built from its settings and every
tensor is loaded strictly into them, so a missing, extra, misshapen or non-finite array is a clear error."""

from __future__ import annotations

import json
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from stagegym.wrappers.model_file import FittedOn, ModelFileError, from_json, read_model_zip, safetensors_arrays
from stagegym.wrappers.teleop.config import MODEL_FORMAT, MODEL_VERSION, TeleopConfig
from stagegym.wrappers.teleop.nets import load_weights, weights

if TYPE_CHECKING:
    from stagegym.wrappers.teleop.model import TeleopModel

REFIT = "fit a new one with `stagegym rewards fit teleop-replay --data DEMOS.h5 --out teleop.zip`"
MEMBER = "arrays.safetensors"
#: the arrays besides the networks' weights, and the names of their shapes
TABLES = ("row.mean", "row.std", "reference.rows", "reference.progress")


@dataclass
class TeleopDocument:
    """``model.json`` of a teleop-replay file."""

    format: str
    version: int
    config: TeleopConfig
    fitted_on: FittedOn
    train_seeds: list[list[int]]
    reference_rows: int

    def __post_init__(self) -> None:
        self.config.validate()
        if not 1 <= self.reference_rows <= 10**7:
            raise ValueError(f"reference_rows must be in [1, 1e7], got {self.reference_rows}")


def save_model(model: TeleopModel, path: str | Path) -> None:
    """Write the fitted ``model`` to ``path``."""
    from safetensors.numpy import save as st_save

    doc = TeleopDocument(MODEL_FORMAT, MODEL_VERSION, model.config, model.fitted_on, model.seeds or [], len(model.reference))
    arrays = {**weights(model.dcae, "dcae."), **weights(model.tdnn, "tdnn.")}
    arrays.update(dict(zip(TABLES, (model.mean, model.std, model.reference, model.reference_progress))))
    blob = st_save({k: np.ascontiguousarray(v) for k, v in arrays.items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("model.json", json.dumps(asdict(doc), indent=1))
        z.writestr(MEMBER, blob)


def _read(path: Path, members: tuple[str, ...]):
    return read_model_zip(path, fmt=MODEL_FORMAT, version=MODEL_VERSION, required=(MEMBER,), read=members, refit=REFIT)


def read_document(path: str | Path) -> TeleopDocument:
    """The checked ``model.json`` of the file at ``path``, without decompressing its arrays."""
    path = Path(path)
    return from_json(TeleopDocument, _read(path, ()).document, f"{path}: model.json")


def load_model(cls: type[TeleopModel], path: str | Path) -> TeleopModel:
    """Read a file written by :func:`save_model`; anything that is not one is a ModelFileError saying what to do."""
    path = Path(path)
    doc = read_document(path)
    arrays = safetensors_arrays(_read(path, (MEMBER,)).members[MEMBER], str(path), REFIT)

    def bad(what: str) -> ModelFileError:
        return ModelFileError(f"{path}: {what}; {REFIT}.")

    unknown = sorted(k for k in arrays if k not in TABLES and not k.startswith(("dcae.", "tdnn.")))
    if unknown:
        raise bad(f"{MEMBER} holds arrays no teleop-replay model has ({unknown[:5]})")
    c, n = doc.config, doc.reference_rows
    shapes = {"row.mean": (c.row,), "row.std": (c.row,), "reference.rows": (n, c.row), "reference.progress": (n,)}
    for key, shape in shapes.items():
        arr = arrays.get(key)
        if arr is None or arr.shape != shape or arr.dtype != np.float32 or not np.isfinite(arr).all():
            got = None if arr is None else f"{arr.dtype} {arr.shape}"
            raise bad(f"{key} must be finite float32 of shape {shape} (from model.json), got {got}")
    if not (arrays["row.std"] > 0).all():
        raise bad("row.std must be positive")
    model = cls(c)
    try:
        load_weights(model.dcae, arrays, "dcae.")
        load_weights(model.tdnn, arrays, "tdnn.")
    except ValueError as exc:
        raise bad(f"the networks' weights do not fit the settings in model.json ({exc})") from exc
    model.dcae.eval()
    model.tdnn.eval()
    model.mean, model.std = arrays["row.mean"], arrays["row.std"]
    model.reference, model.reference_progress = arrays["reference.rows"], arrays["reference.progress"]
    model.fitted_on, model.seeds = doc.fitted_on, doc.train_seeds
    return model


__all__ = ["REFIT", "TeleopDocument", "load_model", "read_document", "save_model"]
