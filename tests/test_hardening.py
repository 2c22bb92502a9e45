"""Hostile input gets a clear error, loses nothing and runs no code.

One section per part: envs and experts, the `play` command, reward model files, benchmark records and
the bench command. Each test is a case that once crashed, hung or was silently accepted.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

import stagegym  # noqa: F401
from stagegym.cli import app as main_app
from tests.conftest import ENV_IDS

runner = CliRunner()


# ---------------------------------------------------------------------------------------------- envs
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("obs_mode", ["state", "pixels+state"])
@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_diverged_step_returns_a_finite_observation_inside_the_space(env_id, obs_mode):
    """A target marker thrown to 1e40 m is finite in float64 (MuJoCo does not flag it) but overflows the
    float32 observation: the step must end the episode as unstable with an observation still in the space."""
    env = gym.make(env_id, obs_mode=obs_mode, depth=obs_mode != "state").unwrapped
    env.reset(seed=0)
    assert env.model.nmocap > 0
    env.data.mocap_pos[:] = 1e40
    obs, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
    assert truncated and not terminated and info["sim_unstable"] is True
    parts = obs.values() if isinstance(obs, dict) else [obs]
    assert all(np.isfinite(p).all() for p in parts)
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(env.action_space.shape))
    env.close()


@pytest.mark.parametrize("noise", [float("nan"), float("inf"), -0.1, "loud"])
def test_expert_refuses_noise_that_is_not_a_finite_std(noise):
    env = gym.make(ENV_IDS[0]).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="noise must be a finite number >= 0"):
        env.expert(noise=noise)
    assert math.isclose(env.expert(noise=0.1).noise, 0.1)


@pytest.mark.parametrize(
    "args,match",
    [
        (["--expert", "--mistake", "bogus"], "unknown mistake 'bogus'"),
        (["--seed", "-1"], "--seed"),
        (["--expert", "--noise", "nan"], "noise must be a finite number"),
    ],
)
def test_play_rejects_bad_options_with_a_message_and_exit_2(args, match):
    result = runner.invoke(main_app, ["play", "PushBall", *args])
    assert result.exit_code == 2, result.output
    assert match in " ".join(result.output.split()) and "Traceback" not in result.output
    assert not isinstance(result.exception, (ValueError, TypeError))
