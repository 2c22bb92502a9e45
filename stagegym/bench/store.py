"""The results file: one JSON record per finished run, appended so that a kill never corrupts it.

Each record is serialised to one line and written with a *single* ``os.write`` to a descriptor
opened with ``O_APPEND``, then ``fsync``'d. On Linux an append of one buffer to a regular file is
not interleaved with other appends, and a process killed before the write leaves no trace of the
record; the only damage a crash (power loss, full disk) can do is a truncated *last* line, which
:func:`read_records` skips with a warning and, with ``repair=True``, cuts off so the next append
starts on a clean line. Finished runs are therefore never lost, and a resumed bench re-runs exactly
the runs whose records are missing.

One bench at a time writes a results file: :class:`ResultsLock` holds an exclusive ``fcntl.flock``
on ``<results>.lock`` for as long as a bench runs, and a second bench on the same file refuses to
start (it would otherwise run every missing run a second time). The kernel drops the lock when the
holder exits, however it exits, so a killed bench never leaves a stale lock. On a network file system
the lock only excludes benches on other machines where the file system implements ``flock`` across
clients (NFSv4, or NFSv3 with its lock manager; Linux emulates ``flock`` there with POSIX locks); on
mounts without cross-client locks (``nolock`` / ``local_lock=all`` NFS, many FUSE and SMB mounts) run
one bench per results file.
"""

from __future__ import annotations

import json
import math
import os
import socket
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


class InvalidRecordWarning(UserWarning):
    """A line of a results file is JSON but not a record of the expected shape
    (:mod:`stagegym.bench.records`); it was skipped and left in place."""


class ResultsPathError(ValueError):
    """A results path that is not a regular file, nor a new file in a writable directory."""


class BenchBusyError(RuntimeError):
    """Another bench holds the lock of the results file."""


class ResultsWriteError(RuntimeError):
    """A record could not be appended (a full disk, a lost mount); the file holds every record before it."""


def check_results_path(path: str | Path) -> Path:
    """``path`` if it is a regular file or a file that can be created, else a ResultsPathError.

    A device (``/dev/full``, ``/dev/zero``) or a FIFO given as ``--out`` would be read without end when
    the bench looks for finished runs, and appends to it would vanish."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not path.is_file():
            raise ResultsPathError(
                f"{path} is not a regular file (a directory, device, pipe or broken link); give a results file such as runs/NAME/results.jsonl."
            )
        return path
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent  # the bench creates missing folders
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ResultsPathError(f"cannot create {path}: {parent} is not a writable directory.")
    return path


def lock_path(results: str | Path) -> Path:
    """The lock file of a results file (left in place after a run: removing it could race a new bench)."""
    results = Path(results)
    return results.with_name(results.name + ".lock")


class ResultsLock:
    """An exclusive, non-blocking ``flock`` on the results file's lock file, for one bench at a time
    (see the module docstring for what it guarantees and where). Use as a context manager."""

    def __init__(self, results: str | Path) -> None:
        self.results = Path(results)
        self.path = lock_path(results)
        self._fd: int | None = None

    def acquire(self) -> ResultsLock:
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 256).decode(errors="replace").strip()
            os.close(fd)
            raise BenchBusyError(
                f"another stagegym bench ({holder or 'holder unknown'}) is running on {self.results}; wait for it to finish "
                "(the same command then resumes what is left) or give this one another --out."
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            import fcntl

            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> ResultsLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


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
    """All complete, valid records of a results file (missing file: none).

    A partial last line (a killed write) is skipped with :class:`TruncatedRecordWarning`; with
    ``repair=True`` it is cut off (or, if it is valid JSON lacking only its newline, the newline is
    added) so that appends start on a fresh line. Unparseable lines in the middle are skipped with
    :class:`CorruptRecordWarning`, and JSON lines that are not records of the expected shape with
    :class:`InvalidRecordWarning`; both are left in place.
    """
    from stagegym.bench.records import record_problem

    path = Path(path)
    if not path.exists():
        return []
    check_results_path(path)
    data = path.read_bytes()
    body_end = data.rfind(b"\n") + 1  # everything before is complete lines
    records: list[dict[str, Any]] = []
    lines = data[:body_end].split(b"\n")[:-1]
    for lineno, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            warnings.warn(f"{path}:{lineno}: skipping a line that is not a JSON record.", CorruptRecordWarning, stacklevel=2)
            continue
        problem = record_problem(rec)
        if problem is not None:
            warnings.warn(f"{path}:{lineno}: skipping a line that is not a valid record ({problem})", InvalidRecordWarning, stacklevel=2)
            continue
        records.append(rec)
    tail = data[body_end:]
    if tail.strip():
        try:
            rec = json.loads(tail)
            complete = isinstance(rec, dict)
        except (json.JSONDecodeError, UnicodeDecodeError):
            complete = False
        if complete:
            problem = record_problem(rec)
            if problem is None:
                records.append(rec)
            else:
                warnings.warn(f"{path}:{len(lines) + 1}: skipping a line that is not a valid record ({problem})", InvalidRecordWarning, stacklevel=2)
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
