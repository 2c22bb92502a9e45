"""Reading reward model files: they come from strangers, so every byte is checked before it is used.

Every learned reward of stagegym saves one zip: ``model.json`` (a format tag, a version, settings and
what the model was fitted on) plus binary members (safetensors arrays, skops estimators). This module
is the one reader of such files, shared by every plugin:

* :func:`read_model_zip` opens a *regular file* only (a FIFO or ``/dev/zero`` would be read forever),
  refuses member names it was not told to expect, and caps each member's and the total uncompressed
  size twice: from the zip's directory before anything is read, and by a bounded read that stops one
  byte past the cap, so a header that lies about a size cannot get more through. ``model.json`` is
  strict JSON (``NaN`` and ``Infinity`` are refused) and its format tag and version are checked.
* :func:`check_zip_bytes` applies the same caps to a zip held in memory (a skops estimator is one).
* :func:`from_json` builds a dataclass from a JSON object, checking every field against its type
  annotation (:mod:`stagegym.schema`), so a wrong type is a :class:`ModelFileError` naming the field,
  not an ``AttributeError`` deep inside loading.
* :class:`FittedOn` is what every model records about its demonstrations: env id, image size and the
  camera, the env kwargs a model depends on and :meth:`~stagegym.wrappers.base.LearnedReward.check_env`
  compares against the env it is asked to score.

Nothing here imports code named by a file: plugins check names against registered entry points.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from stagegym import schema

MiB = 2**20

T = TypeVar("T")


class ModelFileError(ValueError):
    """A reward model file that is corrupt, oversized, of another kind, or holds a field of the wrong type."""


@dataclass(frozen=True)
class ZipLimits:
    """Caps on what a model file may make stagegym read. A fitted model is far below them (the largest
    models, KNN over unselected HOG features of a large dataset, hold ~150 MB of training rows); a
    file above them is refused before it is decompressed.

    Attributes:
        json_bytes: ``model.json`` (settings and metadata only).
        member_bytes: any other member, uncompressed.
        total_bytes: all members together, uncompressed (nested zips included).
        members: entries of a nested zip (a skops estimator stores one array per entry).
    """

    json_bytes: int = 4 * MiB
    member_bytes: int = 512 * MiB
    total_bytes: int = 1024 * MiB
    members: int = 100_000


LIMITS = ZipLimits()


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON (a model file holds finite numbers only)")


def parse_json(raw: bytes, where: str) -> dict[str, Any]:
    """A JSON object from ``raw`` (strict: no NaN/Infinity, UTF-8), or a ModelFileError saying what is wrong."""
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_refuse_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ModelFileError(f"{where} is not valid JSON ({exc}).") from exc
    if not isinstance(doc, dict):
        raise ModelFileError(f"{where} must hold a JSON object, not a {type(doc).__name__}.")
    return doc


def _check_directory(infos: list[zipfile.ZipInfo], where: str, limits: ZipLimits, caps: dict[str, int]) -> None:
    """Refuse duplicate names and sizes over the caps, from the zip's directory alone."""
    names = [i.filename for i in infos]
    if len(set(names)) != len(names):
        raise ModelFileError(f"{where} names a member twice; it was not written by stagegym.")
    total = 0
    for info in infos:
        cap = caps.get(info.filename, limits.member_bytes)
        if info.file_size > cap:
            raise ModelFileError(f"{where}: member {info.filename} is {info.file_size} bytes uncompressed, over the cap of {cap}; refusing to read it.")
        total += info.file_size
    if total > limits.total_bytes:
        raise ModelFileError(f"{where} unpacks to {total} bytes, over the cap of {limits.total_bytes}; refusing to read it.")


def _bounded_read(z: zipfile.ZipFile, info: zipfile.ZipInfo, cap: int, where: str) -> bytes:
    """The member's bytes, reading at most one more than its header claims (and than ``cap``), in
    chunks, so neither a lying header nor the decompressor can make it hold more."""
    limit = min(info.file_size, cap) + 1
    chunks, size = [], 0
    with z.open(info) as fh:
        while size < limit:
            chunk = fh.read(min(limit - size, 2**20))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    data = b"".join(chunks)
    if len(data) > cap or len(data) != info.file_size:
        raise ModelFileError(
            f"{where}: member {info.filename} holds more or fewer bytes than its header says ({info.file_size}); the file is forged or damaged."
        )
    return data


def _damaged(where: str, exc: Exception, refit: str) -> ModelFileError:
    return ModelFileError(f"{where} is damaged or not a model file ({type(exc).__name__}: {exc}); {refit}.")


@dataclass
class ModelZip:
    """What :func:`read_model_zip` returns: the checked ``model.json`` and the raw bytes of the other members."""

    document: dict[str, Any]
    members: dict[str, bytes]


def read_model_zip(
    path: str | Path,
    *,
    fmt: str,
    version: int,
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
    read: tuple[str, ...] | None = None,
    refit: str,
    limits: ZipLimits = LIMITS,
) -> ModelZip:
    """Open the model file at ``path`` (see the module docstring) and check it holds a ``fmt`` model.

    ``required`` and ``optional`` are every member name the file may have besides ``model.json``;
    ``read`` the ones to return (default: all present), so a caller that needs only the metadata does
    not decompress the arrays. ``version`` is the newest model version this stagegym reads. ``refit``
    says how to make a good file (the end of every error message).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no reward model at {path}; {refit}.")
    if not path.is_file():
        raise ModelFileError(f"{path} is not a regular file (a directory, device or pipe); a model file is a zip on disk.")
    where = str(path)
    allowed = {"model.json", *required, *optional}
    try:
        z = zipfile.ZipFile(path)
    except zipfile.BadZipFile as exc:
        raise ModelFileError(f"{where} is not a {fmt} file (not a zip: corrupt, truncated or another format); {refit}.") from exc
    except OSError as exc:
        raise _damaged(where, exc, refit) from exc
    try:
        with z:
            infos = z.infolist()
            names = {i.filename for i in infos}
            unknown = sorted(names - allowed)
            if unknown:
                raise ModelFileError(f"{where} has members {unknown} that a {fmt} file never holds; {refit}.")
            missing = sorted({"model.json", *required} - names)
            if missing:
                raise ModelFileError(f"{where} is a zip but not a {fmt} file (missing {missing}); {refit}.")
            _check_directory(infos, where, limits, {"model.json": limits.json_bytes})
            by_name = {i.filename: i for i in infos}
            raw_doc = _bounded_read(z, by_name["model.json"], limits.json_bytes, where)
            wanted = sorted(names - {"model.json"}) if read is None else [m for m in read if m in names]
            members = {m: _bounded_read(z, by_name[m], limits.member_bytes, where) for m in wanted}
    except ModelFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - CRC and zlib errors, unsupported compression or encryption of a forged file
        raise _damaged(where, exc, refit) from exc
    doc = parse_json(raw_doc, f"{where}: model.json")
    found = doc.get("format")
    if found != fmt:
        raise ModelFileError(f"{where} holds a {found!r} model, not {fmt!r}; {refit}.")
    found_version = doc.get("version")
    if not isinstance(found_version, int) or isinstance(found_version, bool) or found_version < 1:
        raise ModelFileError(f"{where}: model.json field 'version' must be a positive int, got {found_version!r}; {refit}.")
    if found_version > version:
        raise ModelFileError(f"{where} was written by a newer stagegym (model version {found_version}, this one reads {version}); upgrade stagegym.")
    return ModelZip(doc, members)


def check_zip_bytes(data: bytes, where: str, limits: ZipLimits = LIMITS) -> None:
    """Refuse a zip held in memory (a skops estimator) whose entries unpack past ``limits``, before a
    library that trusts its headers reads it."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            infos = z.infolist()
    except zipfile.BadZipFile as exc:
        raise ModelFileError(f"{where} is not a zip (corrupt or truncated).") from exc
    if len(infos) > limits.members:
        raise ModelFileError(f"{where} has {len(infos)} entries, over the cap of {limits.members}.")
    _check_directory(infos, where, limits, {})


def safetensors_arrays(raw: bytes, where: str, refit: str) -> dict[str, Any]:
    """The numpy arrays of a safetensors member (no code runs), or a ModelFileError naming the damage."""
    from safetensors.numpy import load as st_load

    try:
        return st_load(raw)
    except Exception as exc:  # noqa: BLE001 - safetensors errors of a damaged member
        raise ModelFileError(f"{where}: arrays.safetensors is damaged ({type(exc).__name__}: {exc}); {refit}.") from exc


# ---------------------------------------------------------------------------------------------- schema
def from_json(cls: type[T], data: Any, where: str) -> T:
    """The dataclass ``cls`` built from the JSON object ``data`` with every field's type checked
    (:func:`stagegym.schema.from_json`); anything wrong is a ModelFileError naming the field."""
    return schema.from_json(cls, data, where, error=ModelFileError)


# ---------------------------------------------------------------------------------------------- metadata
@dataclass
class FittedOn:
    """What a model's demonstrations were recorded from: the env and the observation camera's image.

    ``camera`` None (files written before the camera was recorded, or hand-made datasets) means the
    env's default camera; :meth:`image_kwargs` resolves it, so the camera is always checked.
    """

    env_id: str
    width: int
    height: int
    camera: str | None

    def __post_init__(self) -> None:
        for key in ("width", "height"):
            value = getattr(self, key)
            if not 16 <= value <= 1024:
                raise ValueError(f"{key}={value} is not an image size (16 to 1024 pixels)")

    def image_kwargs(self) -> dict[str, Any]:
        """``width``, ``height`` and ``camera`` (a name, the env's default one if none was recorded)."""
        from stagegym.envs.registry import default_camera

        out: dict[str, Any] = {"width": self.width, "height": self.height}
        camera = self.camera or default_camera(self.env_id)
        if camera is not None:
            out["camera"] = camera
        return out


__all__ = [
    "LIMITS",
    "FittedOn",
    "ModelFileError",
    "ModelZip",
    "ZipLimits",
    "check_zip_bytes",
    "from_json",
    "parse_json",
    "read_model_zip",
    "safetensors_arrays",
]
