"""Stage-terminal model files: one zip of ``model.json`` (config, metadata), ``arrays.safetensors`` and
skops-serialised scikit-learn estimators loaded with a trust list, so nothing in a file can run code."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from stagegym.wrappers.features import feature_from_state
from stagegym.wrappers.features.select import ZScoreSelector
from stagegym.wrappers.stage_terminal.config import MODEL_FORMAT, MODEL_VERSION, ModelFileError, StageTerminalConfig
from stagegym.wrappers.stage_terminal.heads import ClassifierHead, ProgressHead
from stagegym.wrappers.stage_terminal.siamese import SiameseTerminal

if TYPE_CHECKING:
    from stagegym.wrappers.stage_terminal.model import StageTerminalModel


def save_model(model: StageTerminalModel, path: str | Path) -> None:
    """Write ``model`` (fitted) to ``path``."""
    from safetensors.numpy import save as st_save

    if not model.fitted:
        raise RuntimeError("fit the model before saving it")
    if model.feature_external:
        raise RuntimeError("this model was fitted on features of a TCN trained elsewhere (feature_fitted=True); refit it normally to save it")
    fconf, farrays = model.feature.state()
    arrays: dict[str, np.ndarray] = {f"feature.{k}": v for k, v in farrays.items()}
    arrays["perceptual.mean"] = model.perceptual_mean
    arrays["perceptual.std"] = model.perceptual_std
    for which in ("stage", "terminal"):
        sel = getattr(model, f"select_{which}")
        if sel is not None:
            arrays.update(sel.to_arrays(f"select_{which}."))
    if model.siamese is not None:
        arrays.update({f"siamese.{k}": v for k, v in model.siamese.arrays().items()})
    doc = {
        "format": MODEL_FORMAT, "version": MODEL_VERSION, "config": model.config.to_json(), "meta": model.meta,
        "num_stages": model.num_stages, "feature": fconf, "terminal_constant": model.terminal_constant,
        "siamese": model.siamese.config() if model.siamese is not None else None,
    }  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = st_save({k: np.ascontiguousarray(v) for k, v in arrays.items()})
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("model.json", json.dumps(doc, indent=1))
        z.writestr("arrays.safetensors", blob)
        z.writestr("stage.skops", model.stage_head.to_bytes())
        if model.terminal_head is not None:
            z.writestr("terminal.skops", model.terminal_head.to_bytes())
        if model.progress_head is not None:
            z.writestr("progress.skops", model.progress_head.to_bytes())


def _read(path: str | Path, members: tuple[str, ...]) -> tuple[dict, dict[str, bytes]]:
    """``model.json`` of the model file at ``path`` (format and version checked) and the raw bytes of
    ``members`` present in it; anything that is not a readable stage-terminal file is a ModelFileError."""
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
            raw = {m: z.read(m) for m in members if m in names}
    except zipfile.BadZipFile as exc:
        raise ModelFileError(f"{path} is not a stage-terminal model file (not a zip: corrupt or truncated); refit it.") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: model.json is corrupt ({exc}); refit the model.") from exc
    except ModelFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - zlib errors of a damaged file
        raise ModelFileError(f"{path} is damaged ({type(exc).__name__}: {exc}); refit the model.") from exc
    if doc.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path} holds a {doc.get('format')!r} model, not {MODEL_FORMAT!r}.")
    if int(doc.get("version", 0)) > MODEL_VERSION:
        raise ModelFileError(f"{path} was written by a newer stagegym (model version {doc['version']}); upgrade stagegym.")
    return doc, raw


def read_document(path: str | Path) -> dict:
    """``model.json`` alone (config, metadata): what a caller needs without loading the estimators."""
    return _read(path, ())[0]


def load_model(cls: type[StageTerminalModel], path: str | Path) -> StageTerminalModel:
    """Read a model written by :func:`save_model`, refusing anything that is not one with a ModelFileError."""
    from safetensors.numpy import load as st_load

    doc, raw = _read(path, ("arrays.safetensors", "stage.skops", "terminal.skops", "progress.skops"))
    try:
        arrays = st_load(raw["arrays.safetensors"])
    except Exception as exc:  # noqa: BLE001 - safetensors errors of a damaged entry
        raise ModelFileError(f"{path}: arrays.safetensors is damaged ({type(exc).__name__}: {exc}); refit the model.") from exc
    stage_bytes, term_bytes = raw["stage.skops"], raw.get("terminal.skops")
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
    if raw.get("progress.skops") is not None:
        model.progress_head = ProgressHead.from_bytes(model.config.classifier, raw["progress.skops"], str(path))
    if model.terminal_head is None and model.siamese is None and model.terminal_constant is None:
        raise ModelFileError(f"{path} has no terminal classifier; refit the model.")
    return model
