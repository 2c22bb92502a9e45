"""The ABB family's hooks for the batched vector env: controller and arm observation over a shard's envs.

Both are the compiled kernels of the single env (``stagegym.envs.abb.kernels``), called once per vector step
on the shard's ``mujoco.batch`` rows instead of one env's ``MjData``: the controls are written straight into
the shard's physics rows (no per-env state copy), and each env's controller memory lives in a row of one
array here (``ArmController.use_state_row``). The same machine code runs for one env and for a batch, so a
batched env's step equals a single env's bit for bit; ``tests/envs/test_vector.py`` checks it over episodes
and resets. What stays per env: the task's own observation terms.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stagegym.envs.abb.kernels import arm_apply, arm_obs
from stagegym.envs.vector import BatchedHooks

if TYPE_CHECKING:
    from stagegym.envs.abb.base import AbbDeskEnv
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
        qpos, _, site_xpos, site_xmat, _, _ = self._rows
        buf = np.empty((len(ids), out.shape[1]), dtype=np.float64)
        arm_obs(ids.astype(np.int64, copy=False), buf, self.ee, qpos, self._qvel, site_xpos, site_xmat, self._targets, *self._obs_args)
        for row, j in enumerate(ids.tolist()):
            envs[j]._task_obs_into(buf[row, 24:])
        out[:] = buf.astype(np.float32)
