"""Stable-Baselines3 runs on the envs as a user would plug it in."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.vec_env import SubprocVecEnv  # noqa: E402


def test_ppo_mlp_on_subproc_vec_env():
    # subprocesses start fresh interpreters: the "module:" prefix makes them import stagegym
    venv = make_vec_env("stagegym:stagegym/PushBall-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv, env_kwargs={"reward_type": "dense"})
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    assert model.num_timesteps == 128
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2, 5) and np.all(np.abs(action) <= 1.0)
    venv.close()


def test_sac_multi_input_on_pixels_and_state():
    env = gym.make("stagegym/Tetris-v0", obs_mode="pixels+state", width=64, height=64)
    model = sb3.SAC("MultiInputPolicy", env, buffer_size=200, learning_starts=32, batch_size=16, seed=0, device="cpu")
    model.learn(48)
    stored = model.replay_buffer.observations
    assert set(stored) == {"pixels", "state"}
    assert stored["pixels"].shape[-3:] == (3, 64, 64)  # SB3 stores images channel-first
    assert stored["pixels"][:32].std() > 5  # real frames were recorded
    assert model.num_timesteps == 48
