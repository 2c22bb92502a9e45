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
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stagegym.envs.base import StageEnv
from stagegym.sim.batched import PhysicsShard, ShardPool


@dataclass
class Shards:
    """How a list of envs is split for batched stepping: contiguous slices, one physics shard, one set of
    batched hooks and one pool thread (the caller's for shard 0) per slice."""

    slices: list[slice]
    physics: list[PhysicsShard]
    hooks: list  # list[BatchedHooks]
    pool: ShardPool

    @classmethod
    def build(cls, envs: Sequence[StageEnv], num_threads: int | None) -> Shards:
        from stagegym.envs.vector import BatchedHooks

        threads = (os.cpu_count() or 1) if num_threads is None or num_threads == 0 else int(num_threads)
        if threads < 1:
            raise ValueError(f"num_threads must be >= 1 (or 0/None for all CPUs); got {num_threads!r}.")
        n = len(envs)
        n_shards = max(1, min(threads, n))
        bounds = np.linspace(0, n, n_shards + 1).round().astype(int)
        slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        physics = [PhysicsShard([e.model for e in envs[s]]) for s in slices]
        hooks_cls = type(envs[0])._batched_hooks() or BatchedHooks
        hooks = [hooks_cls(list(envs[s])) for s in slices]
        for h, p in zip(hooks, physics):
            h.bind(p)
        return cls(slices, physics, hooks, ShardPool(n_shards))

    def shard_of(self, i: int) -> int:
        for k, s in enumerate(self.slices):
            if s.start <= i < s.stop:
                return k
        raise IndexError(f"env {i} is in no shard")

    def local(self, k: int, ids: np.ndarray) -> np.ndarray:
        """The shard-local indices of those global ``ids`` that lie in shard ``k`` (int32, sorted)."""
        s = self.slices[k]
        return (ids[(ids >= s.start) & (ids < s.stop)] - s.start).astype(np.int32)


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
        self._shards = Shards.build(self.envs, num_threads)
        self.num_threads = len(self._shards.slices)
        self.closed = False

    def __len__(self) -> int:
        return len(self.envs)

    def set_state(self, state: np.ndarray, ids: np.ndarray | None = None) -> None:
        """Put twins ``ids`` (default: all) in ``state`` (validated as by :meth:`StageEnv.set_state`)."""
        ids = np.arange(len(self.envs)) if ids is None else np.asarray(ids)
        self.envs[int(ids[0])].set_state(state)  # validates once, with the env's own error messages
        sh = self._shards

        def run(k: int) -> None:
            start = sh.slices[k].start
            for j in sh.local(k, ids).tolist():
                env = self.envs[start + j]
                env.set_state(state)
                sh.physics[k].load(j, env.data)
                sh.hooks[k].after_reset(j)

        sh.pool.run(run)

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

        def run(k: int) -> None:
            local = sh.local(k, ids)
            if not len(local):
                return
            start = sh.slices[k].start
            rows = [row_of[start + j] for j in local.tolist()]
            hooks, phys = sh.hooks[k], sh.physics[k]
            hooks.apply_actions(local, actions[rows])
            hooks.push(local)
            phys.step(None if len(local) == len(phys) else local, self.frame_skip)
            for row, j in zip(rows, local.tolist()):
                env = self.envs[start + j]
                phys.fetch(j, env.data)
                env._tick += 1
                c, u = env._track_step()
                done = bool(env._stages_done.all())
                if done or u:
                    env._needs_reset = True
                completed[row], unstable[row], terminated[row] = c, u, done

        sh.pool.run(run)
        return completed, unstable, terminated

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        sh = self._shards
        try:
            sh.pool.run(lambda k: [env.close() for env in self.envs[sh.slices[k]]])
        finally:
            sh.pool.close()

    def __del__(self) -> None:  # a planner dropped without close() must not leave threads behind
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
