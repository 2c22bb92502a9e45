"""Stable-Baselines3's ``VecEnv`` face of the batched vector env (:class:`stagegym.envs.vector.StageVectorEnv`).

SB3 agents step ``n_envs`` copies through one ``VecEnv``; ``DummyVecEnv`` runs them one after the other
and ``SubprocVecEnv`` pays a pipe round trip per step that, at ~0.7 ms a step, costs more than it saves
on a 2-core machine. This adapter runs them as one :class:`StageVectorEnv` (physics on MuJoCo's threads)
and behaves like ``DummyVecEnv`` over ``gym.make`` envs, step for step: the same observations, rewards
(float32), dones, ``info["terminal_observation"]`` and ``info["TimeLimit.truncated"]`` on the step an
episode ends (then the reset observation), ``seed()`` then ``reset()`` seeding env i with ``seed + i``,
and ``reset_infos``. Tests compare it with ``DummyVecEnv`` bit for bit.

    from stagegym.baselines.vec import BatchedVecEnv
    venv = BatchedVecEnv("stagegym/PushBall-v0", n_envs=8, env_kwargs={"reward_type": "dense"})
    model = stable_baselines3.PPO("MlpPolicy", venv)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from stagegym.envs.vector import StageVectorEnv

#: the ground-truth keys a StageEnv reports, in its order (the adapter rebuilds per-env info dicts)
_INFO_KEYS = ("stage", "stages_done", "stage_completed", "is_success", "potential", "sim_unstable")


class BatchedVecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a :class:`StageVectorEnv` of ``env_id`` (``n_envs`` envs, ``env_kwargs`` for
    ``gym.make``; ``num_threads`` as in :class:`StageVectorEnv`)."""

    def __init__(
        self,
        env_id: str,
        n_envs: int,
        *,
        env_kwargs: dict[str, Any] | None = None,
        num_threads: int | None = None,
        max_episode_steps: int | None = None,
    ) -> None:
        import stagegym  # noqa: F401 - registers the ids

        kwargs = dict(env_kwargs or {})
        spec = gym.spec(env_id)
        if max_episode_steps is None:
            max_episode_steps = kwargs.pop("max_episode_steps", spec.max_episode_steps)
        self.venv: StageVectorEnv = gym.make_vec(
            env_id,
            num_envs=n_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP,
            num_threads=num_threads,
            max_episode_steps=max_episode_steps,
            **kwargs,
        ).unwrapped
        super().__init__(n_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self.render_mode = self.venv.render_mode
        self._actions: np.ndarray | None = None
        self._seeds: list[int | None] = [None] * n_envs

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        obs, infos = self.venv.reset(seed=seeds)
        self._seeds = [None] * self.num_envs
        self.reset_infos = [self._env_info(infos, i) for i in range(self.num_envs)]
        return obs

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._seeds = [seed + i for i in range(self.num_envs)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(actions); call step(actions).")
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        final = infos.get("final_info", {})
        env_infos: list[dict[str, Any]] = []
        for i in range(self.num_envs):
            if dones[i]:
                info = self._env_info(final, i)
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                info["terminal_observation"] = infos["final_obs"][i]
                self.reset_infos[i] = self._env_info(infos, i)
            else:
                info = self._env_info(infos, i)
                info["TimeLimit.truncated"] = False
            env_infos.append(info)
        return obs, rewards.astype(np.float32), dones, env_infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        return list(self.venv.render())

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.venv.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for i in self._get_indices(indices):
            setattr(self.venv.envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        return [getattr(self.venv.envs[i], method_name)(*method_args, **method_kwargs) for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]  # the batched envs carry no wrappers

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
        """Env ``i``'s info dict, with the single env's Python types (int, bool, float, a bool array)."""
        out: dict[str, Any] = {}
        for key in _INFO_KEYS:
            if key in infos and infos[f"_{key}"][i]:
                value = infos[key][i]
                out[key] = value.copy() if isinstance(value, np.ndarray) else value.item()
        return out
