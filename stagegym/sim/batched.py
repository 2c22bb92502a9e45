"""Batched physics for many copies of one task: MuJoCo's own thread-safe batch, and a persistent pool.

Why not ``mujoco.rollout``: a rollout restarts each simulation from an ``mjSTATE_FULLPHYSICS`` row and
returns only that, so the solver's warm start (``qacc_warmstart``) of a step is lost before the next one
and the batched envs drift from single envs after a few steps. ``mujoco.batch.Batch`` with
``persistent=True`` keeps one ``MjData`` per simulation, saves and loads the whole
``mjSTATE_INTEGRATION`` row (warm start included) and can stop a step after the velocity stage, exactly
like :meth:`stagegym.envs.base.StageEnv._simulate` does. Its calls release the GIL.

A :class:`PhysicsShard` is one such batch over a fixed slice of the envs, stepped on ``nthread`` threads of
MuJoCo's own pool; a :class:`ShardPool` runs one callable per shard on persistent Python threads (the
calling thread takes shard 0), for work that must stay with one thread (rendering).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

from stagegym.sim.state import STATE_SPEC

_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)
_NONE = int(mujoco.mjtStage.mjSTAGE_NONE)


class PhysicsShard:
    """The physics of a few envs: one persistent ``mujoco.batch.Batch`` (one MjData per env), called from
    the calling thread, its simulations stepped on ``nthread`` threads (MuJoCo's pool; the caller is one
    of them, so ``nthread=1`` starts none).

    Each env keeps its own ``MjModel`` (``set_models``), so a family that edits its model at run time (a
    heightfield, a mass) stays exact. The env's own ``MjData`` stays the place its Python hooks read and
    write: :meth:`push` copies its state row (controls, mocap poses, ... and the warm start) in,
    :meth:`fetch` copies the whole stepped ``MjData`` back out (Push a Ball: 7.6 us alone, ~17 us per env
    right after a batch step of 32, its caches cold).

    A family whose batched hooks track stages on the rows themselves (``BatchedHooks.tracks``) skips that
    copy: :meth:`mark_stale` notes which envs' ``MjData`` lag behind their rows, and :meth:`sync` copies
    them out only when something reads them (a render, a method call on the env, a planner's reward).
    """

    def __init__(self, models: Sequence[mujoco.MjModel], nthread: int = 1) -> None:
        if not models:
            raise ValueError("PhysicsShard needs at least one model.")
        if nthread < 1:
            raise ValueError(f"PhysicsShard needs nthread >= 1; got {nthread}.")
        self.models = list(models)
        self.nthread = int(min(nthread, len(self.models)))
        self.batch = mujoco.batch.Batch(self.models[0], nsim=len(self.models), nthread=self.nthread, persistent=True)
        self.batch.set_models(self.models)
        self.state = self.batch.state  # (n, nstate) live rows, mjSTATE_INTEGRATION
        #: per simulation: its env's MjData lags behind the row (see mark_stale)
        self.stale = np.zeros(len(self.models), dtype=np.bool_)

    def __len__(self) -> int:
        return len(self.models)

    def load(self, j: int, data: mujoco.MjData) -> None:
        """Make simulation ``j`` a copy of ``data`` just after ``mj_forward`` (a fresh episode): the next
        :meth:`step` starts with ``mj_step2``, as the single env's does."""
        ids = np.array([j], dtype=np.int32)
        self.stale[j] = False
        self.batch.reset(ids, stage=_NONE)
        mujoco.mj_getState(self.models[j], data, self.state[j], STATE_SPEC)
        self.batch.forward(ids, stage=_VEL)

    def push(self, j: int, data: mujoco.MjData) -> None:
        """Copy the inputs an env's hooks wrote into its ``data`` (the whole state row) into simulation ``j``."""
        mujoco.mj_getState(self.models[j], data, self.state[j], STATE_SPEC)

    def step(self, ids: np.ndarray | None, nstep: int) -> None:
        """``nstep`` substeps of simulations ``ids`` (None: all), ending after the velocity stage of the new
        state (positions, contacts and Jacobians current, as after ``mj_step1``)."""
        if ids is not None and len(ids) == 0:
            return
        self.batch.step(ids, nstep=nstep, stage=_VEL)

    def fetch(self, j: int, data: mujoco.MjData) -> None:
        """Copy simulation ``j``'s whole ``MjData`` into ``data``."""
        self.batch.get_data(j, data)

    def mark_stale(self, ids: np.ndarray) -> None:
        """The envs ``ids`` stepped without :meth:`fetch`: their ``MjData`` lag behind the rows until :meth:`sync`."""
        self.stale[ids] = True

    def sync(self, j: int, data: mujoco.MjData) -> bool:
        """Bring ``data`` (env ``j``'s own ``MjData``) up to its row if it lags behind; whether it did (the caller
        then moves the env's ``_tick``, as for any change of its physics)."""
        if not self.stale[j]:
            return False
        self.batch.get_data(j, data)
        self.stale[j] = False
        return True

    def close(self) -> None:
        """Free the batch and its threads (the shard is unusable afterwards)."""
        self.batch = self.state = None


class OwnPhysics:
    """The physics of envs whose family steps its own physics (overrides ``StageEnv._simulate``, e.g. to
    update a soil model between substeps): each env's ``_simulate`` on its own ``MjData``, with the
    :class:`PhysicsShard` interface, so the batched envs stay exact for such a family too (its physics
    runs on the pool's threads, but not inside one MuJoCo call)."""

    def __init__(self, envs: Sequence[Any]) -> None:
        self.envs = list(envs)

    def __len__(self) -> int:
        return len(self.envs)

    def load(self, j: int, data: mujoco.MjData) -> None:
        """Nothing to copy: the env's own data is the simulation."""

    def push(self, j: int, data: mujoco.MjData) -> None:
        """Nothing to copy: the env's own data is the simulation."""

    def step(self, ids: np.ndarray | None, nstep: int) -> None:
        del nstep  # the env's _simulate knows its frame skip
        for j in range(len(self.envs)) if ids is None else ids.tolist():
            self.envs[j]._simulate()

    def fetch(self, j: int, data: mujoco.MjData) -> None:
        """Nothing to copy: the env's own data is the simulation."""

    def sync(self, j: int, data: mujoco.MjData) -> bool:
        """Nothing to copy: the env's own data is the simulation."""
        return False

    def close(self) -> None:
        """Nothing to free: the envs own their data."""


class ShardPool:
    """Persistent worker threads, one per shard but the first (the calling thread runs shard 0).

    :meth:`run` calls ``fn(k)`` for every shard ``k`` at once and returns their results in order; an
    exception in any shard is raised in the caller after all shards finished. :meth:`close` stops and
    joins the threads (the batched env's ``close()``), so no thread outlives its env.
    """

    def __init__(self, num_shards: int, name: str = "stagegym-shard") -> None:
        if num_shards < 1:
            raise ValueError(f"ShardPool needs at least one shard; got {num_shards}.")
        self.num_shards = num_shards
        self._tasks: list[queue.SimpleQueue] = [queue.SimpleQueue() for _ in range(num_shards - 1)]
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._threads = [
            threading.Thread(target=self._worker, args=(k + 1, q), name=f"{name}-{k + 1}", daemon=True)
            for k, q in enumerate(self._tasks)
        ]
        for t in self._threads:
            t.start()
        self.closed = False

    def _worker(self, k: int, tasks: queue.SimpleQueue) -> None:
        while True:
            fn = tasks.get()
            if fn is None:
                return
            try:
                self._done.put((k, True, fn(k)))
            except BaseException as exc:  # noqa: BLE001 - handed to the caller, which re-raises
                self._done.put((k, False, exc))

    def run(self, fn: Callable[[int], Any]) -> list[Any]:
        if self.closed:
            raise RuntimeError("ShardPool.run after close(); make a new batched env.")
        for q in self._tasks:
            q.put(fn)
        results: list[Any] = [None] * self.num_shards
        errors: list[BaseException] = []
        try:
            results[0] = fn(0)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)
        for _ in self._tasks:
            k, ok, value = self._done.get()
            if ok:
                results[k] = value
            else:
                errors.append(value)
        if errors:
            raise errors[0]
        return results

    def run_on(self, k: int, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` on shard ``k``'s thread alone (e.g. what must use that thread's GL contexts)."""
        if k == 0:
            return fn()
        out = self.run(lambda s: fn() if s == k else None)
        return out[k]

    @property
    def threads_alive(self) -> int:
        return sum(t.is_alive() for t in self._threads)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for q in self._tasks:
            q.put(None)
        for t in self._threads:
            t.join(timeout=10.0)
