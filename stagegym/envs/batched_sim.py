"""BatchedSim: K twins of one env stepped together, the planners' batched :meth:`StageEnv.simulate`.

A sampling planner scores K candidate action sequences from the same root state. One scratch env steps
them one after another; a :class:`BatchedSim` holds K twins (:meth:`StageEnv.copy`) and steps all of
them at once through the same machinery as the batched vector env (``stagegym.envs.vector``): the
family's batched hooks for the controller, each env's physics in a persistent ``mujoco.batch`` shard,
shards on a persistent thread pool. Every twin ends each step exactly as a single env's
``simulate`` would leave it (tests check states and scores bit for bit), so a planner can switch
between the two freely.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from stagegym.envs.base import StageEnv
from stagegym.sim.batched import OwnPhysics, PhysicsPool, PhysicsShard, ShardPool


#: the calling thread's shard, relative to a worker's, in barrier stepping: it also runs the Python of
#: all shards (measured on Push a Ball, 2 threads: that Python is 75-170 us per env step against ~280 us of
#: physics, so an even split leaves the workers waiting; a half share balances 8-16 envs)
MAIN_SHARE = 0.5


@dataclass
class Shards:
    """How a list of envs is split for batched stepping: contiguous slices, one physics shard and one set
    of batched hooks per slice, and the threads that run them.

    Two ways to run a step (:meth:`step`): ``pipelined`` (state observations): the calling thread runs
    every shard's Python and the physics goes to :class:`PhysicsPool` workers. Without ``overlap`` (the
    default): ``threads`` shards; once every control is written, shards 1.. step on the workers and shard
    0 (a :data:`MAIN_SHARE` share, none for very few envs) on the calling thread, then the Python of all
    shards runs. With ``overlap``: ``2 x threads`` shards,
    each handed to a worker as soon as its controls are written, so the Python of one runs beside the
    physics of others; it hands the GIL back and forth more often, which on a loaded 2-core machine
    cost more than the overlap gained (measured). Otherwise (pixel observations, where
    rendering dominates) each shard is owned by one :class:`ShardPool` thread that runs its Python,
    physics and rendering (GL contexts stay on the thread that made them).
    """

    slices: list[slice]
    physics: list[PhysicsShard | OwnPhysics]
    hooks: list  # list[BatchedHooks]
    pool: ShardPool | None
    workers: PhysicsPool | None
    overlap: bool = True
    #: whether the calling thread steps shard 0 itself (barrier stepping)
    main_steps: bool = True

    @classmethod
    def build(cls, envs: Sequence[StageEnv], num_threads: int | None, *, pipelined: bool = True, overlap: bool = True) -> Shards:
        from stagegym.envs.vector import BatchedHooks

        threads = (os.cpu_count() or 1) if num_threads is None or num_threads == 0 else int(num_threads)
        if threads < 1:
            raise ValueError(f"num_threads must be >= 1 (or 0/None for all CPUs); got {num_threads!r}.")
        n = len(envs)
        n_shards = max(1, min(2 * threads if pipelined and overlap else threads, n))
        main_steps = True
        if pipelined and not overlap and n_shards > 1:
            # the calling thread also runs every shard's Python, so its own shard is smaller
            weights = np.array([MAIN_SHARE] + [1.0] * (n_shards - 1))
            bounds = np.concatenate([[0], np.floor(np.cumsum(weights)[:-1] / weights.sum() * n), [n]]).astype(int)
            main_steps = bounds[1] > 0
            if not main_steps:  # too few envs for a share: every shard goes to a worker
                bounds = np.concatenate([[0], np.linspace(0, n, n_shards)[1:].round()]).astype(int)
        else:
            bounds = np.linspace(0, n, n_shards + 1).round().astype(int)
        slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        cls_env = type(envs[0])
        if cls_env._simulate is StageEnv._simulate and not cls_env.own_physics:
            physics = [PhysicsShard([e.model for e in envs[s]]) for s in slices]
            hooks_cls = type(envs[0])._batched_hooks() or BatchedHooks
        else:  # the family steps its own physics: each env's _simulate, the family's per-env hooks
            physics = [OwnPhysics(envs[s]) for s in slices]
            hooks_cls = BatchedHooks
        hooks = [hooks_cls(list(envs[s])) for s in slices]
        for h, p in zip(hooks, physics):
            h.bind(p)
        if pipelined and overlap:
            return cls(slices, physics, hooks, None, PhysicsPool(min(threads, n_shards)), True)
        if pipelined:  # the caller steps shard 0 itself (if it has a share): the other shards on workers
            workers = len(slices) - 1 if main_steps else len(slices)
            return cls(slices, physics, hooks, None, PhysicsPool(workers) if workers > 0 else None, False, main_steps)
        return cls(slices, physics, hooks, ShardPool(n_shards), None)

    @property
    def threads(self) -> int:
        """Threads that run physics at once."""
        if self.pool is not None:
            return self.pool.num_shards
        if self.overlap or not self.main_steps:
            return self.workers.threads if self.workers is not None else 1
        return len(self.slices)

    @property
    def threads_alive(self) -> int:
        """Threads this object started that still run (the caller's own is not counted)."""
        if self.pool is not None:
            return self.pool.threads_alive
        return self.workers.threads_alive if self.workers is not None else 0

    def each(self, fn: Callable[[int], Any]) -> list[Any]:
        """``fn(k)`` for every shard: on the shard's own thread, or (pipelined) here, one after another."""
        if self.pool is not None:
            return self.pool.run(fn)
        return [fn(k) for k in range(len(self.slices))]

    def step(self, pre: Callable[[int], np.ndarray], post: Callable[[int, np.ndarray], None], nstep: int) -> None:
        """One control step of every shard: ``pre(k)`` writes the controls and returns the shard-local ids to
        step, then ``nstep`` physics substeps of those, then ``post(k, ids)``."""

        def physics(k: int, ids: np.ndarray) -> None:
            self.physics[k].step(None if len(ids) == len(self.physics[k]) else ids, nstep)

        if self.pool is not None:

            def run(k: int) -> None:
                ids = pre(k)
                physics(k, ids)
                post(k, ids)

            self.pool.run(run)
            return
        pending: list[tuple[int, np.ndarray, Any]] = []
        try:
            if self.overlap:  # each shard's physics starts as soon as its controls are written
                for k in range(len(self.slices)):
                    ids = pre(k)
                    pending.append((k, ids, self.workers.submit(physics, k, ids) if len(ids) else None))
            else:  # all controls first, then every shard's physics at once, shard 0's on this thread
                ready = [(k, pre(k)) for k in range(len(self.slices))]
                first = 1 if self.main_steps else 0
                pending = [(k, ids, self.workers.submit(physics, k, ids) if len(ids) else None) for k, ids in ready[first:]]
                if self.main_steps:
                    if len(ready[0][1]):
                        physics(*ready[0])
                    pending.insert(0, (*ready[0], None))
        finally:
            for _, _, future in pending:  # never leave a shard stepping behind an error
                if future is not None:
                    future.exception()
        for k, ids, future in pending:
            if future is not None:
                future.result()
            post(k, ids)

    def shard_of(self, i: int) -> int:
        for k, s in enumerate(self.slices):
            if s.start <= i < s.stop:
                return k
        raise IndexError(f"env {i} is in no shard")

    def local(self, k: int, ids: np.ndarray) -> np.ndarray:
        """The shard-local indices of those global ``ids`` that lie in shard ``k`` (int32, sorted)."""
        s = self.slices[k]
        return (ids[(ids >= s.start) & (ids < s.stop)] - s.start).astype(np.int32)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
        if self.workers is not None:
            self.workers.close()


class BatchedSim:
    """``count`` twins of ``env`` (no render mode; ``overrides`` as for :meth:`StageEnv.copy`), stepped together.

    :meth:`set_state` puts some or all twins in one state (from :meth:`StageEnv.get_state`);
    :meth:`simulate` advances them by one control step each, like :meth:`StageEnv.simulate` (no
    observation). :attr:`envs` are the twins themselves, for their public readings (``potential``,
    ``stage``, ``observe()``, ``ground_truth()``). ``num_threads``: shards (0 or None: all CPUs).
    """

    def __init__(self, env: StageEnv, count: int, *, num_threads: int | None = None, **overrides) -> None:
        if count < 1:
            raise ValueError(f"BatchedSim needs count >= 1; got {count}.")
        kwargs = {"render_mode": None, **overrides}
        self.envs: list[StageEnv] = [env.copy(**kwargs) for _ in range(count)]
        self.frame_skip = self.envs[0].frame_skip
        self._shards = Shards.build(self.envs, num_threads, pipelined=True, overlap=False)
        self.num_threads = self._shards.threads
        self.closed = False

    def __len__(self) -> int:
        return len(self.envs)

    @property
    def threads_alive(self) -> int:
        """Worker threads still running (0 after :meth:`close`)."""
        return self._shards.threads_alive

    def set_state(self, state: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Put twins ``ids`` (default: all) in ``state`` (validated as by :meth:`StageEnv.set_state`)."""
        ids = np.arange(len(self.envs)) if ids is None else np.asarray(ids)
        sh = self._shards
        for k in range(len(sh.slices)):
            start = sh.slices[k].start
            for j in sh.local(k, ids).tolist():
                env = self.envs[start + j]
                env.set_state(state)
                sh.physics[k].load(j, env.data)
                sh.hooks[k].after_reset(j)

    def simulate(self, actions: np.ndarray, ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control step of twins ``ids`` (default: all) with ``actions`` (one float64 row each, inside
        the action box); returns per twin the stage completed (-1 if none), whether the physics diverged
        and whether the task is now complete."""
        if self.closed:
            raise RuntimeError("BatchedSim is closed.")
        ids = np.arange(len(self.envs)) if ids is None else np.asarray(ids)
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape[0] != len(ids):
            raise ValueError(f"simulate: one action row per twin; got {actions.shape[0]} rows for {len(ids)} twins.")
        completed = np.full(len(ids), -1, dtype=np.int64)
        unstable = np.zeros(len(ids), dtype=bool)
        terminated = np.zeros(len(ids), dtype=bool)
        sh = self._shards
        row_of = {int(i): r for r, i in enumerate(ids.tolist())}

        def rows(k: int, local: np.ndarray) -> list[int]:
            start = sh.slices[k].start
            return [row_of[start + j] for j in local.tolist()]

        def pre(k: int) -> np.ndarray:
            local = sh.local(k, ids)
            if len(local):
                sh.hooks[k].apply_actions(local, actions[rows(k, local)])
                sh.hooks[k].push(local)
            return local

        def post(k: int, local: np.ndarray) -> None:
            start, phys = sh.slices[k].start, sh.physics[k]
            for row, j in zip(rows(k, local), local.tolist()):
                env = self.envs[start + j]
                phys.fetch(j, env.data)
                env._tick += 1
                c, u = env._track_step()
                done = bool(env._stages_done.all())
                if done or u:
                    env._needs_reset = True
                completed[row], unstable[row], terminated[row] = c, u, done

        sh.step(pre, post, self.frame_skip)
        return completed, unstable, terminated

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        sh = self._shards
        try:
            sh.each(lambda k: [env.close() for env in self.envs[sh.slices[k]]])
        finally:
            sh.close()

    def __del__(self) -> None:  # a planner dropped without close() must not leave threads behind
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
