"""Bad input gets a clear error; diverging physics ends the episode instead of crashing."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from tests.conftest import ENV_IDS

#: an ABB desk env: 5-d actions and the `control` kwarg these checks use
ABB_ID = "stagegym/KitAssembly-v0"


@pytest.fixture
def env():
    e = gym.make(ABB_ID).unwrapped
    e.reset(seed=0)
    return e


def test_wrong_action_shape(env):
    with pytest.raises(ValueError, match=r"shape \(5,\).*got shape \(4,\)"):
        env.step(np.zeros(4, dtype=np.float32))


@pytest.mark.parametrize("bad", [np.array(["a"] * 5), np.zeros(5, dtype=bool), np.zeros(5, dtype=complex)])
def test_wrong_action_dtype(env, bad):
    with pytest.raises(ValueError, match="real-valued float array"):
        env.step(bad)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_action(env, value):
    a = np.zeros(5, dtype=np.float32)
    a[2] = value
    with pytest.raises(ValueError, match=r"NaN or inf at index \[2\]"):
        env.step(a)


def test_out_of_range_actions_are_clipped(env):
    state = env.get_state()
    big = env.step(np.full(5, 50.0))[0]
    env.set_state(state)
    unit = env.step(np.ones(5))[0]
    assert np.array_equal(big, unit)


def test_integer_and_list_actions_are_accepted(env):
    state = env.get_state()
    a = env.step([0, 0, 1, 0, -1])[0]
    env.set_state(state)
    b = env.step(np.array([0.0, 0.0, 1.0, 0.0, -1.0], dtype=np.float32))[0]
    assert np.array_equal(a, b)


def test_step_before_reset():
    e = gym.make(ABB_ID).unwrapped
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        e.step(np.zeros(5))


def test_step_after_episode_end_needs_reset(env):
    env._stages_done[:] = True  # pretend the task was finished
    env._needs_reset = True
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(5))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"obs_mode": "rgb"}, "obs_mode='rgb' is not one of"),
        ({"reward_type": "shaped"}, "reward_type='shaped' is not one of"),
        ({"control": "torque"}, "control='torque' is not one of"),
        ({"render_mode": "ansi"}, "render_mode='ansi' is not supported"),
        ({"depth": True}, "depth=True needs a pixel observation"),
        ({"width": 8}, "width=8 must be an integer between 16 and 1024"),
        ({"camera": "nope"}, "camera='nope' is not one of"),
    ],
)
def test_bad_kwargs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ABB_ID, **kwargs)


def test_unknown_kwarg_names_the_argument():
    with pytest.raises(TypeError, match="frame_rate"):
        gym.make(ABB_ID, frame_rate=10)


def test_reset_options_rejected(env):
    with pytest.raises(ValueError, match="takes no options"):
        env.reset(seed=0, options={"foo": 1})


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_diverging_physics_truncates(env_id):
    e = gym.make(env_id).unwrapped
    e.reset(seed=0)
    e.data.qvel[:] = 1e12  # an exploding state, as a bad model edit or a huge impulse would give
    obs, reward, terminated, truncated, info = e.step(np.zeros(e.action_space.shape))
    assert truncated and not terminated
    assert info["sim_unstable"] is True
    assert np.isfinite(obs).all()
    with pytest.raises(RuntimeError, match="reset"):
        e.step(np.zeros(e.action_space.shape))
    # a reset brings the env back to a healthy episode
    e.reset(seed=0)
    assert e.step(np.zeros(e.action_space.shape))[4]["sim_unstable"] is False


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_set_state_refuses_non_finite_states(env, value):
    state = env.get_state()
    bad = state.copy()
    bad[3] = value
    with pytest.raises(ValueError, match=r"set_state got NaN or inf at index \[3\]"):
        env.set_state(bad)
    with pytest.raises(ValueError, match="expects a flat array of shape"):
        env.set_state(state[:-1])
    assert np.array_equal(env.get_state(), state), "a refused state changes nothing"
