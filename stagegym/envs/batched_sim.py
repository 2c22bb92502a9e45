"""BatchedSim: K twins of one env stepped together, the planners' batched :meth:`StageEnv.simulate`.

A sampling planner scores K candidate action sequences from the same root state. One scratch env steps
them one after another; a :class:`BatchedSim` holds K twins (:meth:`StageEnv.copy`) and steps all of
them at once through the same machinery as the batched vector env (``stagegym.envs.vector``): the
family's batched hooks for the controller, the physics of all twins in one persistent ``mujoco.batch``
stepped on MuJoCo's own threads. Every twin ends each step exactly as a single env's ``simulate``
would leave it (tests check states and scores bit for bit), so a planner can switch between the two
freely. With ``simulate(..., sync=False)`` a family that tracks its stages on the batch's rows (the ABB tasks)
leaves the twins' own ``MjData`` behind their rows (their stage and potential stay current) until
:meth:`BatchedSim.sync`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from stagegym.envs.base import StageEnv
from stagegym.sim.batched import OwnPhysics, PhysicsShard, ShardPool


@dataclass
class Shards:
    """How a list of envs is split for batched stepping: contiguous slices, one physics shard and one set
    of batched hooks per slice, and the threads that run them.

    Two ways to run a step (:meth:`step`):

    * ``fused`` (a family on MuJoCo's own physics, state or pixel observations): one shard over every env, whose
      ``mujoco.batch`` steps all of them on ``threads`` threads of MuJoCo's own pool in one GIL-free call
      from the calling thread, which runs all the Python (controller, stage checks, observations) before
      and after it. Measured on Push a Ball, 2 cores: the physics of 2 envs in one such call scales
      1.9x, while handing shards to Python worker threads lost 150-250 us per step to thread wake-ups and
      GIL hand-offs (about the cost of a whole env step): stepped that way, 2-4 envs ran slower than one.
      Its pixel frames come from worker processes (``stagegym.envs.render_pool``).
    * otherwise (a family that steps its own physics or edits its model while it runs): ``threads``
      shards, each owned by one :class:`ShardPool` thread that runs its Python, physics and rendering
      (GL contexts stay on the thread that made them).
    """

    slices: list[slice]
    physics: list[PhysicsShard | OwnPhysics]
    hooks: list  # list[BatchedHooks]
    pool: ShardPool | None

    @classmethod
    def build(cls, envs: Sequence[StageEnv], num_threads: int | None) -> Shards:
        """Shards for ``envs``: fused for a family on MuJoCo's own stepping, else one per thread."""
        from stagegym.envs.vector import BatchedHooks

        threads = (os.cpu_count() or 1) if num_threads is None or num_threads == 0 else int(num_threads)
        if threads < 1:
            raise ValueError(f"num_threads must be >= 1 (or 0/None for all CPUs); got {num_threads!r}.")
        n = len(envs)
        threads = min(threads, n)
        cls_env = type(envs[0])
        if cls_env._simulate is StageEnv._simulate and not cls_env.own_physics:
            hooks_cls = cls_env._batched_hooks() or BatchedHooks
            slices = [slice(0, n)]
            physics: list[PhysicsShard | OwnPhysics] = [PhysicsShard([e.model for e in envs], nthread=threads)]
            pool = None
        else:  # the family steps its own physics: each env's _simulate, the family's per-env hooks
            hooks_cls = BatchedHooks
            bounds = np.linspace(0, n, threads + 1).round().astype(int)
            slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
            physics = [OwnPhysics(envs[s]) for s in slices]
            pool = ShardPool(len(slices))
        hooks = [hooks_cls(list(envs[s])) for s in slices]
        for h, p in zip(hooks, physics):
            h.bind(p)
        return cls(slices, physics, hooks, pool)

    @property
    def fused(self) -> bool:
        return self.pool is None

    @property
    def threads(self) -> int:
        """Threads that run physics at once."""
        return self.physics[0].nthread if self.pool is None else self.pool.num_shards

    @property
    def threads_alive(self) -> int:
        """Python threads this object started that still run (MuJoCo's own pool, which a fused batch
        frees on :meth:`close`, is not a Python thread)."""
        return 0 if self.pool is None else self.pool.threads_alive

    def each(self, fn: Callable[[int], Any]) -> list[Any]:
        """``fn(k)`` for every shard: on the shard's own thread, or (fused) here."""
        if self.pool is not None:
            return self.pool.run(fn)
        return [fn(0)]

    def step(self, pre: Callable[[int], np.ndarray], post: Callable[[int, np.ndarray], None], nstep: int) -> None:
        """One control step of every shard: ``pre(k)`` writes the controls and returns the shard-local ids to
        step, then ``nstep`` physics substeps of those, then ``post(k, ids)``."""

        def run(k: int) -> None:
            ids = pre(k)
            if len(ids):
                self.physics[k].step(None if len(ids) == len(self.physics[k]) else ids, nstep)
            post(k, ids)

        self.each(run)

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
        """Stop the shard threads and free the physics (a fused batch's MuJoCo threads with it)."""
        try:
            if self.pool is not None:
                self.pool.close()
        finally:
            for h in self.hooks:
                h.close()
            for p in self.physics:
                p.close()


class BatchedSim:
    """``count`` twins of ``env`` (no render mode; ``overrides`` as for :meth:`StageEnv.copy`), stepped together.

    :meth:`set_state` puts some or all twins in one state (from :meth:`StageEnv.get_state`);
    :meth:`simulate` advances them by one control step each, like :meth:`StageEnv.simulate` (no
    observation). :attr:`envs` are the twins themselves, for their public readings (``potential``,
    ``stage``, and after a ``simulate(..., sync=False)`` only once :meth:`sync` ran: ``observe()``,
    ``ground_truth()``, ``get_state()``). ``num_threads``: MuJoCo threads stepping them (0 or None: all CPUs).
    """

    def __init__(self, env: StageEnv, count: int, *, num_threads: int | None = None, **overrides) -> None:
        if count < 1:
            raise ValueError(f"BatchedSim needs count >= 1; got {count}.")
        kwargs = {"render_mode": None, **overrides}
        self.envs: list[StageEnv] = [env.copy(**kwargs) for _ in range(count)]
        self.frame_skip = self.envs[0].frame_skip
        self._shards = Shards.build(self.envs, num_threads)
        self.num_threads = self._shards.threads
        self.closed = False

    def __len__(self) -> int:
        return len(self.envs)

    @property
    def threads_alive(self) -> int:
        """Python worker threads still running (0 after :meth:`close`)."""
        return self._shards.threads_alive

    def _twins(self, ids: np.ndarray | None):
        """(shard, shard-local index, twin) of each twin of ``ids`` (default: all)."""
        ids = np.arange(len(self.envs)) if ids is None else np.asarray(ids)
        sh = self._shards
        for k in range(len(sh.slices)):
            start = sh.slices[k].start
            for j in sh.local(k, ids).tolist():
                yield k, j, self.envs[start + j]

    def set_state(self, state: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Put twins ``ids`` (default: all) in ``state`` (validated as by :meth:`StageEnv.set_state`)."""
        sh = self._shards
        for k, j, env in self._twins(ids):
            env.set_state(state)
            sh.physics[k].load(j, env.data)
            sh.hooks[k].after_reset(j)

    def simulate(
        self, actions: np.ndarray, ids: np.ndarray | None = None, *, sync: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control step of twins ``ids`` (default: all) with ``actions`` (one float64 row each, inside
        the action box); returns per twin the stage completed (-1 if none), whether the physics diverged
        and whether the task is now complete.

        ``sync=False``: a family whose batched hooks track the stages on the batch's rows (the ABB tasks) then
        leaves the twins' own ``MjData`` behind, which saves a copy of each per step; their ``stage`` and
        ``potential`` stay current, but what reads their physics (``observe()``, ``ground_truth()``,
        ``get_state()``, a reward of the twin) must call :meth:`sync` first. Other families copy every step either way."""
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
            start, phys, hooks = sh.slices[k].start, sh.physics[k], sh.hooks[k]
            on_rows = hooks.tracks and sh.fused
            if on_rows:
                cs, us = hooks.track(local)
                phys.mark_stale(local)
            else:
                cs, us = hooks.track_each(local)
            for row, j, c, u in zip(rows(k, local), local.tolist(), cs.tolist(), us.tolist()):
                env = self.envs[start + j]
                if on_rows and sync and phys.sync(j, env.data):
                    env._tick += 1
                done = env._stage == env._num_stages
                if done or u:
                    env._needs_reset = True
                completed[row], unstable[row], terminated[row] = c, u, done

        sh.step(pre, post, self.frame_skip)
        return completed, unstable, terminated

    def sync(self, ids: np.ndarray | None = None) -> None:
        """Bring the ``MjData`` of twins ``ids`` (default: all) up to date after ``simulate(..., sync=False)``."""
        for k, j, env in self._twins(ids):
            if self._shards.physics[k].sync(j, env.data):
                env._tick += 1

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
