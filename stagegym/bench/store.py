"""The results file: one JSON record per finished run, appended so that a kill never corrupts it.

Each record is serialised to one line and written with a *single* ``os.write`` to a descriptor
opened with ``O_APPEND``, then ``fsync``'d. On Linux an append of one buffer to a regular file is
not interleaved with other appends, and a process killed before the write leaves no trace of the
record; the only damage a crash (power loss, full disk) can do is a truncated *last* line, which
:func:`read_records` skips with a warning and, with ``repair=True``, cuts off so the next append
starts on a clean line. Finished runs are therefore never lost, and a resumed bench re-runs exactly
the runs whose records are missing.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

SCHEMA = "stagegym.bench/1"


class TruncatedRecordWarning(UserWarning):
    """A results file ended in a partial line (a write cut short); the partial record was ignored."""


class CorruptRecordWarning(UserWarning):
    """A line in the middle of a results file is not JSON (edited by hand?); it was skipped."""


def jsonable(obj: Any) -> Any:
    """Plain-JSON version of ``obj``: numpy scalars/arrays to Python, paths to str, NaN/inf to None
    (strict JSON has no NaN, and other readers such as ``jq`` reject it)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def encode_record(record: dict[str, Any]) -> bytes:
    """One line of strict JSON ending in ``\\n`` (``json.dumps`` escapes newlines inside strings)."""
    return (json.dumps(jsonable(record), allow_nan=False, separators=(",", ":")) + "\n").encode()


def append_record(path: str | Path, record: dict[str, Any]) -> None:
    """Append ``record`` as one line with a single write + fsync (see the module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = encode_record(record)
    new_file = not path.exists()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        written = os.write(fd, data)
        while written < len(data):  # only on a full disk or a signal; the reader repairs a cut tail
            written += os.write(fd, data[written:])
        os.fsync(fd)
    finally:
        os.close(fd)
    if new_file:  # make the new directory entry durable too
        try:
            dfd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:  # pragma: no cover - some filesystems refuse fsync on directories
            pass


def read_records(path: str | Path, *, repair: bool = False) -> list[dict[str, Any]]:
    """All complete records of a results file (missing file: none).

    A partial last line (a killed write) is skipped with :class:`TruncatedRecordWarning`; with
    ``repair=True`` it is cut off (or, if it is valid JSON lacking only its newline, the newline is
    added) so that appends start on a fresh line. Unparseable lines in the middle are skipped with
    :class:`CorruptRecordWarning` and left in place.
    """
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    body_end = data.rfind(b"\n") + 1  # everything before is complete lines
    records: list[dict[str, Any]] = []
    for lineno, raw in enumerate(data[:body_end].split(b"\n")[:-1], start=1):
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw)
        except json.JSONDecodeError:
            warnings.warn(f"{path}:{lineno}: skipping a line that is not a JSON record.", CorruptRecordWarning, stacklevel=2)
            continue
        if isinstance(rec, dict):
            records.append(rec)
    tail = data[body_end:]
    if tail.strip():
        try:
            rec = json.loads(tail)
            complete = isinstance(rec, dict)
        except json.JSONDecodeError:
            complete = False
        if complete:
            records.append(rec)
            if repair:
                with open(path, "ab") as fh:
                    fh.write(b"\n")
                    fh.flush()
                    os.fsync(fh.fileno())
        else:
            action = "cut it off" if repair else "ignored it (resume repairs the file)"
            warnings.warn(
                f"{path}: the last line is a truncated record ({len(tail)} bytes, a write cut short by a kill); {action}.",
                TruncatedRecordWarning,
                stacklevel=2,
            )
            if repair:
                with open(path, "r+b") as fh:
                    fh.truncate(body_end)
                    fh.flush()
                    os.fsync(fh.fileno())
    return records


def done_keys(records: list[dict[str, Any]]) -> set[str]:
    """Keys of the runs that finished (error records do not count: resume retries them)."""
    return {r["key"] for r in records if r.get("status") == "ok" and "key" in r}


def move_aside(path: str | Path) -> Path | None:
    """Rename an existing results file to ``<name>.<time>.bak`` (``--overwrite`` never deletes data)."""
    path = Path(path)
    if not path.exists():
        return None
    bak = path.with_name(f"{path.name}.{time.strftime('%Y%m%d-%H%M%S')}.bak")
    os.replace(path, bak)
    return bak
