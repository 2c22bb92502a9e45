"""RenderPool: camera frames of many envs rendered in worker processes, from their physics state rows.

Why processes: CPU rendering (Mesa llvmpipe) does not scale over threads of one process. Measured on Push
a Ball, 64x64, 2 cores: two threads rendering side by side each took 44 % more CPU per frame than one
alone (1.34x in total), while two processes each kept their speed (1.9x). So the batched vector env's
pixel observations come from here: after the batched physics step, the calling process writes the state
rows of the envs to render into shared memory, each worker puts them into its own copy of the env
(``mj_setState`` + ``mj_forward``, what :func:`~stagegym.sim.state.set_physics_state` does) and renders
with the env's own observation code (``env._image_obs()``) into shared memory.

Exactness: a frame depends only on the model and the positions ``mj_forward`` derives from the state row,
so a worker's frame is the frame the env itself renders, bit for bit (tests compare them with single envs).
That holds for a family that never edits its ``MjModel`` while it runs (neither sets
:attr:`StageEnv.own_physics` nor overrides ``_simulate``); other families render on shard threads.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import traceback
from collections.abc import Sequence
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any

import numpy as np


def _arrays(shm: shared_memory.SharedMemory, layout: dict[str, tuple[tuple[int, ...], str]]) -> dict[str, np.ndarray]:
    """Views of one shared block, laid out as ``layout`` (name -> shape, dtype), in order."""
    out, offset = {}, 0
    for name, (shape, dtype) in layout.items():
        arr = np.ndarray(shape, dtype=np.dtype(dtype), buffer=shm.buf, offset=offset)
        out[name] = arr
        offset += arr.nbytes
    return out


def _nbytes(layout: dict[str, tuple[tuple[int, ...], str]]) -> int:
    return sum(int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in layout.values())


def _attach(name: str) -> shared_memory.SharedMemory:
    """Attach to the parent's shared block without making this process its owner: Python before 3.13
    registers every attached block with this process's resource tracker, which would unlink it when the
    worker exits (the parent owns and unlinks it)."""
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name=name, track=False)
    shm = shared_memory.SharedMemory(name=name)
    from multiprocessing import resource_tracker

    resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001 - the name it registered
    return shm


def _serve(fd: int) -> None:
    """A render process (started by :class:`RenderPool` in a fresh interpreter): one env of the family, rendering the
    rows it is sent over the connection on file descriptor ``fd`` until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it closes the pool
    conn = Connection(fd)
    shm = env = None
    try:
        import stagegym  # noqa: F401 - picks the headless GL backend before mujoco is imported

        from stagegym.sim.state import set_physics_state

        entry, env_kwargs, shm_name, layout = conn.recv()
        module, _, name = entry.partition(":")
        env_class = getattr(importlib.import_module(module), name)
        env = env_class(**{**env_kwargs, "render_mode": None})
        shm = _attach(shm_name)
        arrays = _arrays(shm, layout)
        states = arrays.pop("states")
    except Exception:  # noqa: BLE001 - a worker that cannot start says why
        conn.send(("error", traceback.format_exc()))
        conn.close()
        return
    conn.send(("ready", None))
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:  # the parent went away
                break
            if msg is None:
                break
            try:
                for i in msg:
                    set_physics_state(env.model, env.data, states[i])
                    for key, value in env._image_obs().items():
                        arrays[key][i] = value
                conn.send(("ok", None))
            except Exception:  # noqa: BLE001 - reported to the caller, which raises
                conn.send(("error", traceback.format_exc()))
    finally:
        del states, arrays
        env.close()
        shm.close()
        conn.close()


class RenderPool:
    """``workers`` processes rendering the camera observations of ``num_envs`` envs of ``env_class``
    (built in each worker with ``env_kwargs``); ``images`` gives one env's frame shapes and dtypes by key.

    :meth:`start` sends the envs ``ids`` to render (their state rows already written into :attr:`states`,
    one ``mjSTATE_INTEGRATION`` row per env), spread over the workers in contiguous groups; :meth:`wait`
    returns when every worker finished and raises a worker's error. :attr:`images` holds the frames
    (``pixels``, and ``depth`` with ``depth=True``), one row per env. :meth:`close` stops the processes
    and frees the shared memory.
    """

    def __init__(
        self,
        env_class: type,
        env_kwargs: dict[str, Any],
        images: dict[str, tuple[tuple[int, ...], np.dtype]],
        num_envs: int,
        nstate: int,
        workers: int,
        *,
        start_timeout: float = 120.0,
    ) -> None:
        if workers < 1:
            raise ValueError(f"RenderPool needs workers >= 1; got {workers}.")
        layout: dict[str, tuple[tuple[int, ...], str]] = {"states": ((num_envs, nstate), "<f8")}
        for key, (shape, dtype) in images.items():  # one env's frame per key: (H, W, 3) pixels, (H, W, 1) depth
            layout[key] = ((num_envs, *shape), np.dtype(dtype).str)
        self.num_envs, self.closed = num_envs, False
        self._shm = shared_memory.SharedMemory(create=True, size=max(1, _nbytes(layout)))
        arrays = _arrays(self._shm, layout)
        self.states: np.ndarray = arrays.pop("states")
        self.images: dict[str, np.ndarray] = arrays
        # a fresh interpreter per worker (not multiprocessing's fork, which would copy this process's GL
        # and MuJoCo threads' locks, nor its spawn, which re-runs the user's main module)
        entry = f"{env_class.__module__}:{env_class.__qualname__}"
        self._conns: list[Connection] = []
        self._procs: list[subprocess.Popen] = []
        self._busy: list[Connection] = []
        # llvmpipe rasterises in the rendering thread itself: its helper threads save latency for one
        # renderer but cost CPU (a 64x64 frame: 1.2 ms of CPU inline against 1.5 ms with 2 helpers)
        env = {**os.environ, "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "0")}
        try:
            for _ in range(workers):
                parent, child = mp.Pipe()
                command = f"from stagegym.envs.render_pool import _serve; _serve({child.fileno()})"
                proc = subprocess.Popen([sys.executable, "-c", command], pass_fds=(child.fileno(),), env=env)
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
                parent.send((entry, env_kwargs, self._shm.name, layout))
            for conn in self._conns:
                if not conn.poll(start_timeout):
                    raise RuntimeError(f"a render worker did not start within {start_timeout:.0f} s.")
                status, detail = conn.recv()
                if status != "ready":
                    raise RuntimeError(f"a render worker failed to start:\n{detail}")
        except BaseException:
            self.close()
            raise

    @property
    def workers(self) -> int:
        return len(self._procs)

    @property
    def processes_alive(self) -> int:
        return sum(p.poll() is None for p in self._procs)

    def start(self, ids: Sequence[int]) -> None:
        """Hand the envs ``ids`` to the workers (contiguous groups, in order) to render; returns at once."""
        if self.closed:
            raise RuntimeError("RenderPool is closed.")
        ids = list(ids)
        bounds = np.linspace(0, len(ids), self.workers + 1).round().astype(int)
        self._busy = []
        for k, (conn, a, b) in enumerate(zip(self._conns, bounds[:-1], bounds[1:])):
            if b > a:
                try:
                    conn.send(ids[a:b])
                except (BrokenPipeError, ConnectionResetError) as exc:
                    code = self._procs[k].poll()
                    raise RuntimeError(
                        f"render worker {k} has exited (exit code {code}); close this vector env and make a new one."
                    ) from exc
                self._busy.append(conn)

    def wait(self) -> None:
        """Block until every worker handed a group in :meth:`start` is done; raise the first error."""
        errors = []
        for conn in self._busy:
            try:
                status, detail = conn.recv()
            except (EOFError, ConnectionResetError):
                status, detail = "error", "the render worker exited; close this vector env and make a new one"
            if status != "ok":
                errors.append(detail)
        self._busy = []
        if errors:
            raise RuntimeError(f"rendering in a worker process failed:\n{errors[0]}")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for conn in self._conns:
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
        for conn in self._conns:
            conn.close()
        self.states = self.images = None  # type: ignore[assignment]
        self._shm.close()
        self._shm.unlink()
