"""The compiled per-step kernels against MuJoCo's and numpy's own answers on real arm states."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from stagegym.envs.abb.kernels import _chol_solve6, tool_jacobian
from stagegym.sim.kernels import all_finite, clip_action, clip_actions, divergence, pinch, touching


@pytest.fixture(scope="module")
def tetris():
    env = gym.make("stagegym/Tetris-v0").unwrapped
    env.reset(seed=4)
    yield env
    env.close()


def test_tool_jacobian_equals_mj_jac_site(tetris):
    env, rng = tetris, np.random.default_rng(0)
    m, d, h = env.model, env.data, env.arm.h
    jnt = np.array([m.dof_jntid[i] for i in h.dof], dtype=np.int64)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, 5).astype(np.float32))
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, h.tcp)
        jac = np.full((6, 7), np.nan)
        tool_jacobian(0, int(h.tcp), jnt, d.site_xpos[None], d.xanchor[None], d.xaxis[None], jac)
        np.testing.assert_allclose(jac, np.vstack([jacp[:, h.dof], jacr[:, h.dof]]), atol=1e-12)


def test_cholesky_solve_matches_numpy():
    rng = np.random.default_rng(1)
    for _ in range(10):
        j = rng.normal(size=(6, 7))
        a = j @ j.T + 0.0025 * np.eye(6)
        b = rng.normal(size=6)
        x = np.empty(6)
        _chol_solve6(a.copy(), b, x)
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=1e-12)


def test_contact_queries_match_a_numpy_reference():
    env = gym.make("stagegym/Tetris-v0").unwrapped
    env.reset(seed=2)
    expert = env.expert(seed=2)
    seen = {True: 0, False: 0}
    for _ in range(150):
        _, _, terminated, truncated, _ = env.step(expert.act())
        if terminated or truncated:
            break
        d = env.data
        n = d.ncon
        g, frame = d.contact.geom[:n], d.contact.frame[:n]
        obj = env._mask(env._block_geoms)
        left, right = env._pad_mask_left, env._pad_mask_right
        axis = d.site_xmat[env.arm.h.tcp].reshape(3, 3)[:, 0]
        side = (obj[g[:, 0]] | obj[g[:, 1]]) & (np.abs(frame[:, :3] @ axis) > 0.7)
        want = bool(np.any(side & (left[g[:, 0]] | left[g[:, 1]]))) and bool(np.any(side & (right[g[:, 0]] | right[g[:, 1]])))
        got = pinch(g, frame, obj, left, right, axis[0], axis[1], axis[2], 0.7)
        assert got == want
        seen[got] += 1
        pads = env._mask(env._pad_ids)
        want_touch = bool(np.any((pads[g[:, 0]] & obj[g[:, 1]]) | (pads[g[:, 1]] & obj[g[:, 0]])))
        assert touching(g, pads, obj) == want_touch
    assert seen[True] > 0 and seen[False] > 0  # the expert's episode holds the block for part of the time
    env.close()


def test_divergence_counts_warnings_and_non_finite_values():
    warnings = np.zeros(8, dtype=np.int32)
    warnings[[1, 3]] = (2, 5)
    kinds = np.array([1, 3], dtype=np.int64)
    q, v, mocap = np.zeros(4), np.ones(3), np.zeros((1, 3))
    assert divergence(warnings, kinds, q, v, mocap) == (7, True)
    v[1] = np.nan
    assert divergence(warnings, kinds, q, v, mocap) == (7, False)
    v[1], mocap[0, 2] = 0.0, -np.inf
    assert divergence(warnings, kinds, q, v, mocap)[1] is False


def test_clip_action_and_all_finite():
    low, high = np.full(3, -1.0, np.float32), np.full(3, 1.0, np.float32)
    out, finite = clip_action(np.array([0.5, -3.0, 2.0], np.float32), low, high)
    assert finite and out.dtype == np.float64 and out.tolist() == [0.5, -1.0, 1.0]
    _, finite = clip_action(np.array([0.0, np.nan, 0.0]), low, high)
    assert not finite
    assert all_finite(np.zeros(5, np.float32)) and not all_finite(np.array([0.0, np.inf], np.float32))


def test_clip_actions_matches_the_single_env_clip_and_reports_the_first_bad_acting_row():
    low, high = np.array([-1.0, -0.5], np.float32), np.array([1.0, 0.25], np.float32)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-3, 3, size=(6, 2)).astype(np.float32)
    out = np.zeros((6, 2))
    assert clip_actions(actions, low, high, np.ones(6, bool), out) == -1
    for row, action in zip(out, actions):
        assert row.tolist() == clip_action(action, low, high)[0].tolist()  # bit for bit the single env's clip
    actions[4, 1] = np.nan
    actions[2, 0] = np.inf
    rows = np.ones(6, bool)
    assert clip_actions(actions.astype(np.float64), low, high, rows, out) == 2
    rows[2] = False  # env 2 is reset on this step: its action is not used, so it is not an error
    assert clip_actions(actions, low, high, rows, out) == 4
    rows[4] = False
    assert clip_actions(actions, low, high, rows, out) == -1
