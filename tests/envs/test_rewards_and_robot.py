"""The env's own rewards, and the arm's controller."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from stagegym.envs.abb.robot import HOME_QPOS, R_DOWN, yaw_rotation
from tests.conftest import ENV_IDS


def _expert_episode(env_id: str, reward_type: str, seed: int = 0):
    env = gym.make(env_id, reward_type=reward_type)
    obs, info = env.reset(seed=seed)
    potentials = [info["potential"]]
    rewards = []
    expert = env.unwrapped.expert(seed=seed)
    while True:
        obs, r, term, trunc, info = env.step(expert.act(obs))
        rewards.append(r)
        potentials.append(info["potential"])
        if term or trunc:
            return np.array(rewards), np.array(potentials), info


def test_sparse_return_counts_stages(env_id):
    rewards, _, info = _expert_episode(env_id, "sparse")
    n = gym.make(env_id).unwrapped.task.num_stages
    assert info["is_success"]
    assert rewards.sum() == n
    assert set(np.unique(rewards)) <= {0.0, 1.0}


def test_dense_reward_is_potential_difference(env_id):
    rewards, potentials, info = _expert_episode(env_id, "dense")
    assert info["is_success"] and potentials[-1] == 1.0
    np.testing.assert_allclose(rewards, np.diff(potentials), atol=1e-12)
    np.testing.assert_allclose(rewards.sum(), 1.0 - potentials[0], atol=1e-9)
    # the potential jumps up at each stage completion: it is >= k/n once k stages are done
    n = gym.make(env_id).unwrapped.task.num_stages
    assert np.all((potentials >= 0) & (potentials <= 1))
    assert len(np.unique(np.floor(potentials * n + 1e-9))) == n + 1


def test_random_policy_rarely_completes_stages(env_id):
    env = gym.make(env_id)
    env.action_space.seed(0)
    env.reset(seed=0)
    total = 0.0
    for _ in range(100):
        _, r, term, trunc, _ = env.step(env.action_space.sample())
        total += r
        if term or trunc:
            break
    assert total < gym.make(env_id).unwrapped.task.num_stages


@pytest.fixture
def tetris():
    env = gym.make("stagegym/Tetris-v0").unwrapped
    env.reset(seed=0)
    return env


def test_home_posture_points_the_tool_down(tetris):
    d = mujoco.MjData(tetris.model)
    d.qpos[tetris.arm.h.qpos] = HOME_QPOS
    mujoco.mj_forward(tetris.model, d)
    rot = d.site_xmat[tetris.arm.h.tcp].reshape(3, 3)
    assert rot[2, 2] < -0.999  # approach axis straight down
    np.testing.assert_allclose(d.site_xpos[tetris.arm.h.tcp], [0.35, 0.0, 0.18], atol=2e-3)


@pytest.mark.parametrize("goal,yaw", [((0.3, -0.15, 0.05), 0.5), ((0.45, 0.12, 0.02), -0.6), ((0.38, 0.0, 0.2), 1.0)])
def test_ee_control_reaches_targets(tetris, goal, yaw):
    arm = tetris.arm
    goal = np.array(goal)
    for _ in range(60):
        a = np.zeros(5)
        a[:3] = np.clip((goal - arm.target_pos) / arm.pos_step, -1, 1)
        a[3] = np.clip((yaw - arm.target_yaw) / arm.yaw_step, -1, 1)
        tetris.step(a)
    assert np.linalg.norm(arm.tcp_pos() - goal) < 3e-3
    assert abs(arm.tcp_yaw() - yaw) < 0.02
    rot = arm.tcp_mat()
    np.testing.assert_allclose(rot, yaw_rotation(yaw) @ R_DOWN, atol=0.03)


def test_joint_targets_respect_limits_and_speed():
    env = gym.make("stagegym/Tetris-v0", control="joint").unwrapped
    env.reset(seed=0)
    h = env.arm.h
    prev = env.data.qpos[h.qpos].copy()
    for _ in range(40):
        env.step(np.r_[np.ones(7), 0.0])
        ctrl = env.data.ctrl[h.ctrl]
        assert np.all(ctrl <= h.high + 1e-12) and np.all(ctrl >= h.low - 1e-12)
        q = env.data.qpos[h.qpos]
        # per-step motion bounded by the published joint speed limits (plus servo overshoot)
        assert np.all(np.abs(q - prev) <= env.arm.max_dq * 1.5 + 1e-3)
        prev = q.copy()


def test_gripper_opens_and_closes():
    env = gym.make("stagegym/PushBall-v0").unwrapped
    env.reset(seed=0)
    assert env.arm.opening() == pytest.approx(0.05, abs=1e-3)
    for _ in range(12):
        env.step(np.array([0, 0, 0, 0, 1.0]))
    assert env.arm.opening() < 2e-3
    for _ in range(12):
        env.step(np.array([0, 0, 0, 0, -1.0]))
    assert env.arm.opening() == pytest.approx(0.05, abs=1e-3)


def test_jaw_target_term_tells_a_pinch_from_an_empty_hand():
    """State term 24 is the commanded jaw opening minus the opening: an empty hand follows its command (a
    fraction of a millimetre behind while closing, ahead while opening), while jaws that press on the block
    the Tetris expert caught stay millimetres above theirs; the `slip` mistake's jaws stop short of the block
    and never press. So the hand state the stage check reads is in the observation."""
    env = gym.make("stagegym/Tetris-v0")
    jaw = env.unwrapped.proprio_dim - 1
    assert jaw == 24
    for mistake, pinch in ((None, True), ("slip", False)):
        obs, info = env.reset(seed=3)
        assert obs[jaw] == pytest.approx(0.0, abs=1e-6)
        expert = env.unwrapped.expert(mistake=mistake, seed=3)
        terms = []
        for _ in range(80):
            obs, _, term, trunc, info = env.step(expert.act(obs))
            terms.append(obs[jaw])
            if info["stage"] >= 2 or term or trunc:
                break
        terms = np.array(terms)
        if pinch:
            assert info["stages_done"][0] and terms[-1] < -2e-3, terms[-5:]
        else:
            assert not info["stages_done"][0] and terms.min() > -1e-3, terms.min()
    empty = gym.make("stagegym/PushBall-v0")
    obs, _ = empty.reset(seed=0)
    for _ in range(15):  # closing with nothing between the jaws: they follow their target
        obs, *_ = empty.step(np.array([0, 0, 0, 0, 1.0], np.float32))
        assert -1e-3 < obs[jaw] < 1e-4
    assert obs[14] < 2e-3 and abs(obs[jaw]) < 1e-4  # closed, and nothing held


def _sensor_checks(env):
    """Each grasp and touch check of a Tetris or Kit Assembly env, (by its contact sensors, by the contact list),
    and the largest number of contacts a pad sensor found."""
    from stagegym.envs.abb import sensor_kernels as K
    from stagegym.envs.abb.base import AbbDeskEnv

    sd, ids = env.data.sensordata, env._stage_ids
    if env.sensor_kind == K.TETRIS:
        objects = [(env._block_geoms, ids[K.T_LEFT], ids[K.T_RIGHT])]
        floors = [(np.array([env._desk_id]), env._block_geoms, ids[K.T_DESK])]
    else:
        objects = [(env._tray_geoms, ids[K.K_LEFT_TRAY], ids[K.K_RIGHT_TRAY]), (env._nut_geoms, ids[K.K_LEFT_NUT], ids[K.K_RIGHT_NUT])]
        floors = [(env._floor_geom, env._nut_geoms, ids[K.K_FLOOR_NUT])]
    checks = {}
    for n, (geoms, left, right) in enumerate(objects):
        checks[f"held {n}"] = (env._pinch(geoms), AbbDeskEnv._pinch(env, geoms))  # the base class reads the contact list
        checks[f"pads {n}"] = (bool(sd[left] > 0 or sd[right] > 0), env._touching(env._pad_ids, geoms))
    for n, (support, geoms, adr) in enumerate(floors):
        checks[f"support {n}"] = (bool(sd[adr] > 0), env._touching(support, geoms))
    return checks, max(int(sd[adr]) for _, left, right in objects for adr in (left, right))


@pytest.mark.parametrize(
    ("env_id", "modes"),
    [
        # the noisy expert of seed 4 also touches the block with one pad, without a grasp
        ("stagegym/Tetris-v0", [(0, None, 0.0), (1, "slip", 0.0), (2, "drop", 0.0), (3, "random", 0.0), (4, None, 0.3)]),
        ("stagegym/KitAssembly-v0", [(0, None, 0.0), (1, "let_go", 0.0), (2, "drop", 0.0), (3, "random", 0.0), (4, None, 0.3)]),
    ],
)
def test_contact_sensors_hold_what_the_contact_list_holds(env_id, modes):
    """Tetris and Kit Assembly check their grasps (both pads pressing along the closing axis) and touches (pads,
    the desk or the tray floor) on contact sensors, which the batched vector env can read for all its envs at once.
    At every step of experts, their mistake modes, a noisy expert and random actions the sensors answer as MuJoCo's
    contact list does, and no pad sensor runs out of contact slots (so none is missed)."""
    from stagegym.envs.abb.base import PAD_SLOTS

    env = gym.make(env_id).unwrapped
    counts: dict[str, int] = {}
    steps = 0
    rng = np.random.default_rng(0)
    for seed, mode, noise in modes:
        obs, _ = env.reset(seed=seed)
        expert = None if mode == "random" else env.expert(mistake=mode, noise=noise, seed=seed)
        for _ in range(300):
            action = rng.uniform(-1, 1, 5).astype(np.float32) if expert is None else expert.act(obs)
            obs, _, term, trunc, _ = env.step(action)
            checks, most = _sensor_checks(env)
            for name, (by_sensor, by_list) in checks.items():
                assert by_sensor == by_list, (name, seed, mode)
                counts[name] = counts.get(name, 0) + by_sensor
            assert most <= PAD_SLOTS
            steps += 1
            if term or trunc:
                break
    # the episodes grasp each object, touch it with one pad only and leave the support: every answer asked both ways
    held = [k for k in counts if k.startswith("held")]
    assert all(counts[k] >= 30 for k in held), counts
    assert all(counts[k.replace("held", "pads")] > counts[k] for k in held), counts
    assert all(0 < counts[k] < steps for k in counts if k.startswith("support")), counts
