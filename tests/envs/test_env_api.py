"""Gymnasium / SB3 contract tests, parametrised over every registered stagegym id."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import stagegym
from tests.conftest import ENV_IDS, TEMPLATE_ENV_ID, rollout

# Warnings gymnasium's checker may raise for design choices documented in the env classes.
ALLOWED_WARNINGS = (
    "A Box observation space has an unconventional shape",
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
)

#: an ABB desk env: 5-d actions and the `control` kwarg these checks use
ABB_ID = "stagegym/KitAssembly-v0"


def test_every_task_is_registered():
    assert sorted(stagegym.env_ids()) == [
        "stagegym/ClothFold-v0", "stagegym/KitAssembly-v0", "stagegym/PileLoading-v0", "stagegym/PushBall-v0",
        "stagegym/Tetris-v0",
    ]
    stages = {i: gym.make(i).unwrapped.task.num_stages for i in ENV_IDS}
    assert stages == {
        "stagegym/Tetris-v0": 4, "stagegym/KitAssembly-v0": 5, "stagegym/PushBall-v0": 3, "stagegym/PileLoading-v0": 3,
        "stagegym/ClothFold-v0": 3, "stagegym/TemplateReach-v0": 2,
    }


@pytest.mark.parametrize("obs_mode", ["state", "pixels", "pixels+state"])
def test_gymnasium_check_env(env_id, obs_mode):
    env = gym.make(env_id, obs_mode=obs_mode).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ALLOWED_WARNINGS)]
    assert unexpected == []


def test_sb3_check_env(env_id):
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_env_checker.check_env(env, warn=True)
    assert [str(w.message) for w in caught if "infinity" not in str(w.message)] == []


@pytest.mark.parametrize("obs_mode", ["state", "pixels+state"])
def test_seeded_episodes_are_bit_identical(env_id, obs_mode):
    env_a = gym.make(env_id, obs_mode=obs_mode)
    env_b = gym.make(env_id, obs_mode=obs_mode)
    actions = np.random.default_rng(7).uniform(-1, 1, size=(50, *env_a.action_space.shape)).astype(np.float32)
    run_a, run_b = rollout(env_a, actions, seed=123), rollout(env_b, actions, seed=123)
    # run the first env again after other episodes: nothing may leak between episodes
    rollout(env_a, actions[:10], seed=5)
    run_c = rollout(env_a, actions, seed=123)
    assert len(run_a) == len(run_b) == len(run_c) == 51
    for a, b, c in zip(run_a, run_b, run_c):
        for x, y, z in ((a[0], b[0], c[0]),):
            xs = x.values() if isinstance(x, dict) else [x]
            ys = y.values() if isinstance(y, dict) else [y]
            zs = z.values() if isinstance(z, dict) else [z]
            for p, q, r in zip(xs, ys, zs):
                assert np.array_equal(p, q) and np.array_equal(p, r)
        if len(a) == 5:
            assert a[1] == b[1] == c[1]
            assert a[2:4] == b[2:4] == c[2:4]
            info_a, info_b = a[4], b[4]
            assert info_a.keys() == info_b.keys()
            for k in info_a:
                assert np.array_equal(info_a[k], info_b[k]), k


def test_different_seeds_randomise_the_initial_state(env_id):
    env = gym.make(env_id)
    starts = np.stack([env.reset(seed=s)[0] for s in range(5)])
    # every pair of seeds differs, in the arm and in the task's objects
    assert len({s.tobytes() for s in starts}) == 5
    proprio = env.unwrapped.proprio_dim
    assert np.ptp(starts[:, :7], axis=0).max() > 1e-3  # arm joints jittered
    assert np.ptp(starts[:, proprio:], axis=0).max() > 0.02  # props / targets moved by centimetres


#: a family kwarg that is not the default, per env (the ABB desk envs and the template take ``control``)
FAMILY_KWARG = {"stagegym/PileLoading-v0": ("season", "winter"), "stagegym/ClothFold-v0": ("cloth", "untrained")}


def test_pickle_round_trip(env_id):
    key, value = FAMILY_KWARG.get(env_id, ("control", "joint"))
    env = gym.make(env_id, obs_mode="state", reward_type="dense", **{key: value})
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.reward_type == "dense" and clone.unwrapped.init_kwargs[key] == value
    a, _ = env.reset(seed=3)
    b, _ = clone.reset(seed=3)
    assert np.array_equal(a, b)
    act = env.action_space.sample()
    assert np.array_equal(env.step(act)[0], clone.step(act)[0])


def test_async_vector_env():
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make(ABB_ID)] * 2)
    obs, infos = envs.reset(seed=[1, 2])
    assert obs.shape == (2, *gym.make(ABB_ID).observation_space.shape)
    assert not np.array_equal(obs[0], obs[1])
    obs2, rew, term, trunc, infos = envs.step(np.zeros((2, 5), dtype=np.float32))
    assert obs2.shape == obs.shape and rew.shape == (2,)
    assert infos["stage"].shape == (2,)
    envs.close()


def test_get_state_set_state_round_trip(env_id):
    env = gym.make(env_id).unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=11)
    for _ in range(15):
        env.step(rng.uniform(-1, 1, env.action_space.shape))
    snapshot = env.get_state()
    actions = rng.uniform(-1, 1, size=(20, *env.action_space.shape))
    first = [env.step(a) for a in actions]
    env.set_state(snapshot)
    assert np.array_equal(env.get_state(), snapshot)
    second = [env.step(a) for a in actions]
    for (o1, r1, *_rest1, i1), (o2, r2, *_rest2, i2) in zip(first, second):
        assert np.array_equal(o1, o2) and r1 == r2
        assert np.array_equal(i1["stages_done"], i2["stages_done"])
    with pytest.raises(ValueError, match="shape"):
        env.set_state(snapshot[:-1])


def test_set_state_restores_progress_into_a_fresh_env(env_id):
    """A state taken mid-task (stages done) restores into another instance of the same env."""
    env = gym.make(env_id).unwrapped
    obs, _ = env.reset(seed=2)
    expert = env.expert(seed=2)
    for _ in range(400):
        obs, _, term, trunc, info = env.step(expert.act(obs))
        if info["stage"] >= min(2, env.task.num_stages - 1) or term or trunc:
            break
    assert info["stage"] >= min(2, env.task.num_stages - 1) and not term
    other = gym.make(env_id).unwrapped
    other.reset(seed=99)
    other.set_state(env.get_state())
    assert other.stage == env.stage
    a = np.zeros(env.action_space.shape)
    assert np.array_equal(env.step(a)[0], other.step(a)[0])


def test_model_elements_are_named_and_cameras_present(env_id):
    env = gym.make(env_id).unwrapped
    m = env.model
    for kind, count in (("body", m.nbody), ("joint", m.njnt), ("geom", m.ngeom), ("camera", m.ncam), ("actuator", m.nu), ("site", m.nsite)):
        for i in range(count):
            name = mujoco.mj_id2name(m, getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}"), i)
            assert name, f"{env_id}: unnamed {kind} #{i}"
    for cam in env.task.cameras:
        assert m.camera(cam).id >= 0
    assert m.actuator_ctrllimited.all()


def test_every_camera_sees_the_scene(env_id):
    """No camera of a task looks into the void (the ABB wrist camera once faced away from the jaws: all black)."""
    for cam in gym.make(env_id).unwrapped.task.cameras:
        env = gym.make(env_id, obs_mode="pixels", camera=cam, width=32, height=32)
        frame, _ = env.reset(seed=0)
        gray = frame.astype(np.float64).mean(axis=2)
        assert gray.mean() > 20 and gray.std() > 3, f"{env_id}: camera {cam!r} renders a blank frame (mean {gray.mean():.1f}, std {gray.std():.1f})"
        env.close()


@pytest.mark.parametrize("obs_mode,depth", [("state", False), ("pixels", False), ("pixels", True), ("pixels+state", True)])
def test_observation_modes(env_id, obs_mode, depth):
    env = gym.make(env_id, obs_mode=obs_mode, depth=depth, width=48, height=40)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs2, *_ = env.step(env.action_space.sample())
    if obs_mode == "state":
        assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
        assert not np.shares_memory(obs, obs2)
        return
    pixels = obs if isinstance(obs, np.ndarray) else obs["pixels"]
    pixels2 = obs2 if isinstance(obs2, np.ndarray) else obs2["pixels"]
    assert pixels.shape == (40, 48, 3) and pixels.dtype == np.uint8
    assert pixels.std() > 5  # a real image, not a blank buffer
    assert not np.shares_memory(pixels, pixels2)
    if depth:
        d = obs["depth"]
        assert d.shape == (40, 48, 1) and d.dtype == np.float32
        far = env.unwrapped.max_depth
        assert 0.2 < float(d.min()) < 1.5 < float(d.max()) <= far  # metres; the background is clipped to max_depth
        assert not np.shares_memory(d, obs2["depth"])
    if obs_mode == "pixels+state":
        assert obs["state"].shape == (env.unwrapped._state_dim(),)


def test_render_presentation_frame(env_id):
    env = gym.make(env_id, render_mode="rgb_array", render_width=96, render_height=80)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (80, 96, 3) and frame.dtype == np.uint8 and frame.std() > 5
    assert env.metadata["render_fps"] == round(env.unwrapped.task.control_hz)


def test_make_without_import_uses_module_prefix():
    import subprocess
    import sys

    code = (
        "import gymnasium as gym, sys\n"
        "assert 'stagegym' not in sys.modules\n"
        "env = gym.make('stagegym:stagegym/PushBall-v0')\n"
        "print(env.observation_space.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(37,)"  # 25 arm terms + 12 of the task


def test_env_ids_function_matches_gym_registry():
    registered = sorted(k for k in gym.registry if k.startswith("stagegym/"))
    assert registered == sorted([*stagegym.env_ids(), TEMPLATE_ENV_ID])
    assert gym.spec("stagegym/KitAssembly-v0").max_episode_steps == 300


def test_grip_terms_name_the_jaw_opening_and_jaw_target():
    """The ABB envs say which state terms are the gripper's (BODA's grip option reads them); an env without a
    gripper says none, and BODA refuses grip there with the fix."""
    from stagegym.envs.registry import grip_terms
    from stagegym.wrappers.boda.model import _grip_terms

    for env_id in ("stagegym/Tetris-v0", "stagegym/KitAssembly-v0", "stagegym/PushBall-v0"):
        assert grip_terms(env_id) == (14, 24)
    env = gym.make("stagegym/PushBall-v0")
    obs, _ = env.reset(seed=0)
    assert obs[14] == pytest.approx(env.unwrapped.arm.opening(), abs=1e-6)  # term 14: the jaw opening
    assert grip_terms("stagegym/PileLoading-v0") is None and grip_terms("stagegym/NoSuch-v0") is None
    with pytest.raises(ValueError, match="fit BODA with grip=False"):
        _grip_terms("stagegym/PileLoading-v0")
