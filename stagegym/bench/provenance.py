"""What every record says about where it came from: the code version and the host that ran it.

A results file gathers runs from many invocations (resume, merged files, Ray nodes); these fields let
the report say which code produced which numbers, and flag a dirty checkout.
"""

from __future__ import annotations

import os
import platform
import socket
import subprocess
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np


@lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """stagegym's version and, when it runs from a git checkout, the commit and whether it is dirty."""
    import mujoco

    import stagegym

    out: dict[str, Any] = {
        "stagegym": stagegym.__version__,
        "git_commit": None,
        "git_dirty": None,
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
    }
    where = Path(stagegym.__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
        if commit.returncode == 0:
            out["git_commit"] = commit.stdout.strip()
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"], cwd=where, capture_output=True, text=True, timeout=10
            )
            out["git_dirty"] = bool(dirty.stdout.strip()) if dirty.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def host_info(backend: str) -> dict[str, Any]:
    """The machine and process a run executed in, and the backend that dispatched it."""
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "pid": os.getpid(),
        "backend": backend,
    }


__all__ = ["code_version", "host_info"]
