"""The ABB family's hooks for the batched vector env: controller and arm observation over a shard's envs.

Both are the compiled kernels of the single env (``stagegym.envs.abb.kernels``), called once per vector step
on the shard's ``mujoco.batch`` rows instead of one env's ``MjData``: the controls are written straight into
the shard's physics rows (no per-env state copy), and each env's controller memory lives in a row of one
array here (``ArmController.use_state_row``). The same machine code runs for one env and for a batch, so a
batched env's step equals a single env's bit for bit; ``tests/envs/test_vector.py`` checks it over episodes
and resets. The stage tracking and the task's observation terms are compiled kernels over the rows too
(:class:`RowTrackedHooks`: :class:`PushBatchedHooks`, and :class:`SensorTrackedHooks` for Tetris and Kit Assembly),
so a batched step copies no env's ``MjData`` back out. Tetris and Kit Assembly read their grasp and touch checks from
contact sensors of the model, which a batch binds as ``sensordata``; MuJoCo's contact list, which ``mujoco.batch``
does not bind as an array, is not read. A subclass of a task's env that overrides a
hook the kernels replace is tracked per env (its ``MjData`` copied out after each step).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING

import numpy as np

from stagegym.envs.abb.kernels import arm_apply, arm_obs
from stagegym.envs.abb.push_kernels import push_task_obs, push_track
from stagegym.envs.abb.sensor_kernels import sensor_task_obs, sensor_track
from stagegym.envs.guards import DIVERGENCE_WARNINGS
from stagegym.envs.vector import BatchedHooks

if TYPE_CHECKING:
    from stagegym.envs.abb.base import AbbDeskEnv, SensorStageEnv
    from stagegym.envs.abb.push_ball import PushBallEnv
    from stagegym.sim.batched import PhysicsShard


class AbbBatchedHooks(BatchedHooks):
    """The compiled controller and arm observation of :class:`~stagegym.envs.abb.base.AbbDeskEnv` envs."""

    def __init__(self, envs: list[AbbDeskEnv]) -> None:
        super().__init__(envs)
        self.ee = envs[0].control == "ee"
        self._targets = np.zeros((len(self.envs), 4))
        for j, env in enumerate(self.envs):
            env.arm.use_state_row(self._targets[j : j + 1])
        arm = envs[0].arm
        self._kernel_args, self._obs_args = arm.kernel_args, arm.obs_args

    def bind(self, shard: PhysicsShard) -> None:
        super().bind(shard)
        b = shard.batch
        self._rows = tuple(b.bind(f) for f in ("qpos", "ctrl", "site_xpos", "site_xmat", "xanchor", "xaxis"))
        self._qvel = b.bind("qvel")

    def close(self) -> None:
        super().close()
        self._rows = self._qvel = None

    def apply_actions(self, ids: np.ndarray, actions: np.ndarray) -> None:
        qpos, ctrl, site_xpos, site_xmat, xanchor, xaxis = self._rows
        rows = ids.astype(np.int64, copy=False)
        arm_apply(rows, actions, self.ee, qpos, ctrl, site_xpos, site_xmat, xanchor, xaxis, self._targets, *self._kernel_args)

    def push(self, ids: np.ndarray) -> None:
        """Nothing to copy: :meth:`apply_actions` wrote the controls into the shard's rows."""

    def state_obs(self, ids: np.ndarray, out: np.ndarray) -> None:
        envs = self.envs
        qpos, ctrl, site_xpos, site_xmat, _, _ = self._rows
        buf = np.empty((len(ids), out.shape[1]), dtype=np.float64)
        arm_obs(ids.astype(np.int64, copy=False), buf, self.ee, qpos, self._qvel, ctrl, site_xpos, site_xmat, self._targets, *self._obs_args)
        self.task_obs(ids, buf[:, envs[0].proprio_dim :])
        out[:] = buf.astype(np.float32)

    def task_obs(self, ids: np.ndarray, out: np.ndarray) -> None:
        """The task's observation terms of the envs ``ids`` into the rows of ``out`` (here: each env's own)."""
        envs = self.envs
        for row, j in enumerate(ids.tolist()):
            envs[j]._task_obs_into(out[row])


class RowTrackedHooks(AbbBatchedHooks, ABC):
    """The hooks of a task whose stage tracking and task observation terms are compiled kernels over the batch's
    rows (the code the single env runs on its one-row views), so a step copies no env's ``MjData`` back out.
    A subclass names the env class whose hooks the kernels reproduce (:meth:`family`), the width of each env's
    episode-state row (``task_width``: the env keeps its episode constants or latches in a row of one array here,
    ``use_task_row``) and runs its kernels in :meth:`track_rows` and :meth:`task_obs`."""

    #: the env hooks whose work :meth:`track` and :meth:`task_obs` do; a subclass of the env that overrides one
    #: of them is tracked per env instead (each env copied out after every step)
    _TRACKED_HOOKS: tuple[str, ...] = (
        "_track_step", "_after_physics", "_physics_diverged", "_stage_predicate", "_stage_progress", "_compute_potential", "_task_obs_into", "_info",
    )  # fmt: skip
    task_width = 0

    @staticmethod
    @abstractmethod
    def family() -> type:
        """The env class whose hooks the kernels reproduce."""

    def __init__(self, envs: list[AbbDeskEnv]) -> None:
        super().__init__(envs)
        first, family = envs[0], self.family()
        own = [h for h in self._TRACKED_HOOKS if getattr(type(first), h) is not getattr(family, h)]
        self.tracks = not own
        self._task = np.zeros((len(self.envs), self.task_width))  # each env's episode state, one row each
        for j, env in enumerate(self.envs):
            env.use_task_row(self._task[j : j + 1])
        self._num_stages = int(first._num_stages)

    def bind(self, shard: PhysicsShard) -> None:
        super().bind(shard)
        b = shard.batch
        # the batch's live warning counters, (nsim, warning kinds, (lastinfo, number)), as each env's own MjData has them
        self._xpos, self._mocap, self._warning = b.bind("xpos"), b.bind("mocap_pos"), b.warning

    def close(self) -> None:
        super().close()
        self._xpos = self._mocap = self._warning = None

    @abstractmethod
    def track_rows(self, rows, stage, seen, completed, unstable, potential) -> None:
        """The task's tracking kernel over the batch's ``rows`` (see ``push_kernels.push_track``)."""

    @abstractmethod
    def task_obs_rows(self, ids: np.ndarray, out: np.ndarray) -> None:
        """The task's observation kernel over the batch's rows of the envs ``ids``."""

    def task_obs(self, ids: np.ndarray, out: np.ndarray) -> None:
        if self.tracks:
            self.task_obs_rows(ids, out)
        else:  # a subclass with hooks of its own: each env's own terms, from its copied-out MjData
            super().task_obs(ids, out)

    def track(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        envs, local = self.envs, ids.tolist()
        stage = np.array([envs[j]._stage for j in local], dtype=np.int64)
        seen = np.array([envs[j]._divergence_seen for j in local], dtype=np.int64)
        completed = np.empty(len(local), dtype=np.int64)
        unstable = np.empty(len(local), dtype=np.bool_)
        potential = np.empty(len(local))
        self.track_rows(ids.astype(np.int64, copy=False), stage, seen, completed, unstable, potential)
        for r, (j, c, u) in enumerate(zip(local, completed.tolist(), unstable.tolist())):
            env = envs[j]
            env._tick += 1
            env._elapsed += 1
            env._divergence_seen = int(seen[r])
            if not u:
                if c >= 0:
                    env._stages_done[c] = True
                    env._stage = c + 1
                env._potential = float(potential[r])
        return completed, unstable


class PushBatchedHooks(RowTrackedHooks):
    """Push a Ball's hooks: the arm's, plus the stage tracking and the task's observation terms of all the
    shard's envs on the batch's rows (``push_kernels.push_track``)."""

    task_width = 7  # the ball's start, the push line and the start pose (push_kernels.P_SX..)

    @staticmethod
    def family() -> type:
        from stagegym.envs.abb.push_ball import PushBallEnv

        return PushBallEnv

    def __init__(self, envs: list[PushBallEnv]) -> None:
        super().__init__(envs)
        self._push_ids, self._push_consts = envs[0]._push_ids, envs[0]._push_consts

    def task_obs_rows(self, ids: np.ndarray, out: np.ndarray) -> None:
        """Ball position and velocity, target and the ball's start (``PushBallEnv._task_obs``) from the rows."""
        push_task_obs(ids.astype(np.int64, copy=False), out, self._qvel, self._xpos, self._mocap, self._task, self._push_ids)

    def track_rows(self, rows, stage, seen, completed, unstable, potential) -> None:
        qpos, _, site_xpos, _, _, _ = self._rows
        push_track(
            rows, stage, seen, self._num_stages, self._warning, DIVERGENCE_WARNINGS, qpos, self._qvel,
            self._xpos, self._mocap, site_xpos, self._task, self._push_ids, self._push_consts, completed, unstable, potential,
        )  # fmt: skip


class SensorTrackedHooks(RowTrackedHooks):
    """The hooks of the tasks whose stage checks read the model's contact sensors (``SensorStageEnv``: Tetris,
    Kit Assembly): the arm's, plus the stage tracking (with the set-down latch) and the task's observation terms
    on the batch's rows (``sensor_kernels.sensor_track``, ``sensor_kernels.sensor_task_obs``)."""

    task_width = 1  # the set-down latch

    @staticmethod
    def family() -> type:
        from stagegym.envs.abb.base import SensorStageEnv

        return SensorStageEnv

    def __init__(self, envs: list[SensorStageEnv]) -> None:
        super().__init__(envs)
        first = envs[0]
        self._kind, self._ids, self._consts = first.sensor_kind, first._stage_ids, first._stage_consts

    def bind(self, shard: PhysicsShard) -> None:
        super().bind(shard)
        b = shard.batch
        self._xquat, self._xmat, self._mocap_quat, self._sensordata = (b.bind(f) for f in ("xquat", "xmat", "mocap_quat", "sensordata"))

    def close(self) -> None:
        super().close()
        self._xquat = self._xmat = self._mocap_quat = self._sensordata = None

    def task_obs_rows(self, ids: np.ndarray, out: np.ndarray) -> None:
        rows = ids.astype(np.int64, copy=False)
        sensor_task_obs(self._kind, rows, out, self._qvel, self._xpos, self._xquat, self._mocap, self._mocap_quat, self._ids)

    def track_rows(self, rows, stage, seen, completed, unstable, potential) -> None:
        qpos, _, site_xpos, site_xmat, _, _ = self._rows
        sensor_track(
            self._kind, rows, stage, seen, self._num_stages, self._warning, DIVERGENCE_WARNINGS, qpos, self._qvel, self._xpos,
            self._xquat, self._xmat, self._mocap, self._mocap_quat, site_xpos, site_xmat, self._sensordata, self._task, self._ids,
            self._consts, completed, unstable, potential,
        )  # fmt: skip
