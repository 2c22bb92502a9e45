"""Choice of the offscreen OpenGL backend, made before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported. On a machine without a display
the default (GLFW) cannot open a context, so stagegym picks a headless backend itself unless the
user already chose one: EGL when ``libEGL`` is present (works with Mesa llvmpipe on a CPU), else
OSMesa when ``libOSMesa`` is present.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

INSTALL_HINT = (
    "stagegym renders offscreen with EGL or OSMesa. Install one of them, e.g. on Debian/Ubuntu "
    "`apt-get install libegl1 libgl1` (then MUJOCO_GL=egl) or `apt-get install libosmesa6` "
    "(then MUJOCO_GL=osmesa), or set MUJOCO_GL=glfw on a machine with a display."
)


def choose_backend() -> str | None:
    """Set ``MUJOCO_GL`` to a headless backend that this machine has, and return it.

    Leaves an explicit user choice alone. Returns None when nothing usable was found (rendering
    will then raise with :data:`INSTALL_HINT`; state-only environments still work).
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    if "mujoco" in sys.modules:
        # Too late to influence the backend; mujoco already picked its own.
        return None
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return backend
    return None
