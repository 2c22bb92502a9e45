"""Stage-terminal model files: one zip of ``model.json`` (config, metadata), ``arrays.safetensors`` and
skops-serialised scikit-learn estimators loaded with a trust list, so nothing in a file can run code.

The zip is read by the shared model-file reader (size caps, strict JSON, :mod:`stagegym.wrappers.model_file`),
``model.json`` is checked by its schema (:mod:`.document`), and :func:`load_model` checks every count and
shape it records against the arrays and estimators before the model is used."""

from __future__ import annotations

import json
import zipfile
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from stagegym.envs.registry import default_camera
from stagegym.wrappers.features import Feature, feature_from_state
from stagegym.wrappers.features.select import ZScoreSelector
from stagegym.wrappers.model_file import ModelFileError, check_zip_bytes
from stagegym.wrappers.stage_terminal.config import MODEL_FORMAT, MODEL_VERSION
from stagegym.wrappers.stage_terminal.document import check_feature, read_model, refit_hint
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
    try:
        check_feature(fconf["name"], fconf["kwargs"], "this model")  # a file must be self-contained
    except ValueError as exc:
        raise ValueError(f"{exc}; it cannot be saved.") from None
    meta = dict(model.meta)
    if not meta.get("camera"):  # record the camera by name: "the default" changes with the env
        meta["camera"] = default_camera(meta["env_id"])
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
        "format": MODEL_FORMAT, "version": MODEL_VERSION, "config": model.config.to_json(), "meta": meta,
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
        if model.proprio_stage_head is not None:
            z.writestr("proprio_stage.skops", model.proprio_stage_head.to_bytes())
        if model.terminal_head is not None:
            z.writestr("terminal.skops", model.terminal_head.to_bytes())
        if model.progress_head is not None:
            z.writestr("progress.skops", model.progress_head.to_bytes())


def load_model(cls: type[StageTerminalModel], path: str | Path) -> StageTerminalModel:
    """Read a model written by :func:`save_model`, refusing anything that is not one with a ModelFileError.

    Beyond the document's schema (:mod:`.document`), every count and shape it records is checked
    against the arrays and estimators: the feature's output size against the selections, the selected
    sizes against the perceptual statistics and each estimator's input size, the stage count against
    the stage classifier's classes, and the terminal entries against ``config.terminal``.
    """
    from safetensors.numpy import load as st_load

    path = Path(path)
    doc, config, raw = read_model(path, ("arrays.safetensors", *SKOPS_MEMBERS))
    refit = refit_hint(path)
    try:
        arrays = st_load(raw["arrays.safetensors"])
    except Exception as exc:  # noqa: BLE001 - safetensors errors of a damaged entry
        raise ModelFileError(f"{path}: arrays.safetensors is damaged ({type(exc).__name__}: {exc}); {refit}.") from exc
    unknown = sorted(k for k in arrays if not k.startswith(_ARRAY_PREFIXES) and k not in _ARRAY_NAMES)
    if unknown:
        raise ModelFileError(f"{path}: arrays.safetensors holds arrays no stage-terminal model has ({unknown[:5]}); {refit}.")
    for name in SKOPS_MEMBERS:
        if name in raw:
            check_zip_bytes(raw[name], f"{path}: {name}")

    def bad(what: str) -> ModelFileError:
        return ModelFileError(f"{path}: {what}; {refit}.")

    model = cls(config)
    meta = asdict(doc.meta)
    meta["camera"] = doc.meta.image_kwargs().get("camera", doc.meta.camera)  # None: the env's default camera, by name
    model.meta = meta
    model.num_stages = s = doc.num_stages
    try:
        model.feature = feature_from_state(
            {"name": doc.feature.name, "kwargs": doc.feature.kwargs}, {k.removeprefix("feature."): v for k, v in arrays.items() if k.startswith("feature.")}
        )
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # torch: RuntimeError for a misshapen tensor
        raise bad(f"the {doc.feature.name} feature's settings or arrays are wrong ({type(exc).__name__}: {exc})") from exc
    dim = feature_dim(model.feature, doc.meta.height, doc.meta.width)
    if not 1 <= dim <= MAX_FEATURE_DIM:
        raise bad(f"the {doc.feature.name} feature gives {dim} values per frame, outside 1-{MAX_FEATURE_DIM}")
    selected = {}
    for which in ("stage", "terminal"):
        sel = _selector(arrays, f"select_{which}.", dim, bad)
        setattr(model, f"select_{which}", sel)
        selected[which] = (len(sel.kept) if sel is not None else dim) + doc.meta.proprio_dim
    for key in ("perceptual.mean", "perceptual.std"):
        arr = arrays.get(key)
        if arr is None or arr.shape != (s, selected["stage"]) or not np.isfinite(arr).all():
            shape = None if arr is None else arr.shape
            raise bad(f"{key} must be finite of shape (num_stages, stage features) = ({s}, {selected['stage']}), got {shape}")
    if not (arrays["perceptual.std"] > 0).all():
        raise bad("perceptual.std must be positive")
    model.perceptual_mean, model.perceptual_std = arrays["perceptual.mean"], arrays["perceptual.std"]
    model.stage_head = ClassifierHead.from_bytes(config.classifier, raw["stage.skops"], s, str(path))
    if config.proprio_head != ("proprio_stage.skops" in raw):
        raise bad(f"config.proprio_head is {config.proprio_head} but the file {'lacks' if config.proprio_head else 'holds'} proprio_stage.skops")
    visual_dim = selected["stage"] - (doc.meta.proprio_dim if config.proprio_head else 0)
    _check_estimator(model.stage_head.estimator, model.stage_head.classes, visual_dim, range(s), "stage.skops", bad)
    if config.proprio_head:
        model.proprio_stage_head = ClassifierHead.from_bytes(config.classifier, raw["proprio_stage.skops"], s, str(path))
        _check_estimator(model.proprio_stage_head.estimator, model.proprio_stage_head.classes, doc.meta.proprio_dim, range(s), "proprio_stage.skops", bad)
    model.terminal_constant = doc.terminal_constant
    siamese_arrays = {k.removeprefix("siamese."): v for k, v in arrays.items() if k.startswith("siamese.")}
    has_term = "terminal.skops" in raw
    if doc.terminal_constant is not None:
        if has_term or doc.siamese is not None or siamese_arrays:
            raise bad("a model with a constant terminal value has no terminal classifier, yet this one has one")
    elif config.terminal == "siamese":
        if doc.siamese is None or not siamese_arrays or has_term:
            raise bad("config.terminal is 'siamese' but the file lacks the Siamese network (or holds another terminal classifier)")
        if doc.siamese.stack != config.siamese_stack:
            raise bad(f"the Siamese network stacks {doc.siamese.stack} frames, config.siamese_stack says {config.siamese_stack}")
        model.siamese = SiameseTerminal(**asdict(doc.siamese))
        try:
            model.siamese.load_arrays(siamese_arrays)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # torch: RuntimeError for a missing or misshapen tensor
            raise bad(f"the Siamese network's weights do not fit its settings ({type(exc).__name__}: {exc})") from exc
    else:
        if not has_term or doc.siamese is not None or siamese_arrays:
            raise bad(f"config.terminal is {config.terminal!r} but the file lacks terminal.skops (or holds a Siamese network)")
        model.terminal_head = ClassifierHead.from_bytes(config.terminal, raw["terminal.skops"], 2, str(path))
        _check_estimator(model.terminal_head.estimator, model.terminal_head.classes, selected["terminal"], (0, 1), "terminal.skops", bad)
    if "progress.skops" in raw:
        model.progress_head = ProgressHead.from_bytes(config.classifier, raw["progress.skops"], str(path))
        _check_estimator(model.progress_head.estimator, None, selected["stage"], None, "progress.skops", bad)
    return model


#: every array name a model file may hold, whole or by prefix
_ARRAY_NAMES = ("perceptual.mean", "perceptual.std", "select_stage.kept", "select_stage.k", "select_terminal.kept", "select_terminal.k")
_ARRAY_PREFIXES = ("feature.", "siamese.")
SKOPS_MEMBERS = ("stage.skops", "terminal.skops", "progress.skops", "proprio_stage.skops")
#: a feature row longer than this is not one stagegym computes (HOG of a 1024x1024 frame has ~580k)
MAX_FEATURE_DIM = 2**22


def feature_dim(feature: Feature, height: int, width: int) -> int:
    """Values per frame the feature gives for ``height x width`` frames, without computing one."""
    output_dim = getattr(feature, "output_dim", None)
    return int(output_dim(height, width)) if callable(output_dim) else int(feature.dim)


def _selector(arrays: dict[str, np.ndarray], prefix: str, dim: int, bad) -> ZScoreSelector | None:
    """The feature selection saved under ``prefix``, its indices checked against the feature's size."""
    if f"{prefix}kept" not in arrays and f"{prefix}k" not in arrays:
        return None
    kept, k = arrays.get(f"{prefix}kept"), arrays.get(f"{prefix}k")
    if kept is None or k is None or kept.ndim != 1 or kept.dtype.kind not in "iu" or k.shape != (3,) or k.dtype.kind not in "iu":
        raise bad(f"{prefix}kept and {prefix}k must be int arrays (kept 1-D, k of 3 values)")
    if len(kept) == 0 or kept.min() < 0 or kept.max() >= dim or np.any(np.diff(kept) <= 0):
        raise bad(f"{prefix}kept must be distinct sorted feature indices in [0, {dim})")
    if (k < 1).any():
        raise bad(f"{prefix}k must be positive, got {k.tolist()}")
    return ZScoreSelector.from_arrays(arrays, prefix)


def _check_estimator(estimator, classes, n_features: int, allowed_classes, member: str, bad) -> None:
    """An estimator's input size must be the features it is given, its classes among the allowed ones."""
    seen = getattr(estimator, "n_features_in_", None)
    if seen != n_features:
        raise bad(f"{member} takes {seen} features per frame, but the feature and its selection give {n_features}")
    if classes is not None and not set(np.asarray(classes).tolist()) <= set(allowed_classes):
        raise bad(f"{member} predicts classes {np.asarray(classes).tolist()}, outside {list(allowed_classes)}")
