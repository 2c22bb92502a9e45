"""Teleoperation of Cloth Fold: the keyboard's commands, the top view's grasp point, a headless window, the CLI."""

from __future__ import annotations

import os

import numpy as np
import pytest
from typer.testing import CliRunner

from stagegym.cli import app
from stagegym.data import load
from stagegym.envs.nextage.cloth_fold import ClothFoldEnv
from stagegym.envs.nextage.teleop import AUTO, END, MANUAL, MANUAL_STEP, manual_command, top_view_point


def test_manual_keys_move_the_hand_at_the_manual_speed():
    assert np.allclose(manual_command({"up"}), [MANUAL_STEP, 0, 0])  # forward, away from the robot
    assert np.allclose(manual_command({"a"}), [0, MANUAL_STEP, 0])  # to the robot's left
    both = manual_command({"up", "r"})
    assert np.linalg.norm(both) == pytest.approx(MANUAL_STEP) and both[0] > 0 and both[2] > 0
    assert np.allclose(manual_command({"up", "down"}), 0) and np.allclose(manual_command({"x"}), 0)


def test_top_view_pixels_map_to_the_table_points_under_them():
    env = ClothFoldEnv()
    env.reset(seed=0)
    m = env.model
    cam = m.camera("top").id
    centre = top_view_point(env, 0.5, 0.5)
    assert np.allclose(centre, env.data.cam_xpos[cam][:2])
    # the image's top edge is furthest from the robot (+x), its left edge on the robot's left (+y)
    extent = float(m.cam_fovy[cam])
    assert np.allclose(top_view_point(env, 0.5, 0.0) - centre, [extent / 2, 0], atol=1e-9)
    assert np.allclose(top_view_point(env, 0.0, 0.5) - centre, [0, extent / 2], atol=1e-9)


def test_keyboard_window_grasps_where_clicked_and_goes_home_on_enter(monkeypatch):
    """The pygame window on SDL's dummy driver: a click on the top view at a corner runs the automatic grasp
    there, then the manual level, and ENTER returns home."""
    pygame = pytest.importorskip("pygame")
    monkeypatch.setitem(os.environ, "SDL_VIDEODRIVER", "dummy")
    from stagegym.envs.nextage.teleop import KeyboardOperator

    env = ClothFoldEnv()
    obs, _ = env.reset(seed=4)
    op = KeyboardOperator(env, size=96)
    try:
        corner = env.cloth.corner_positions()[0, :2]
        m, cam = env.model, env.model.camera("top").id
        rot = env.data.cam_xmat[cam].reshape(3, 3)
        extent = float(m.cam_fovy[cam])
        rel = np.append(corner, 0) - env.data.cam_xpos[cam]
        u, v = 0.5 + rel @ rot[:, 0] / extent, 0.5 - rel @ rot[:, 1] / extent
        pygame.event.post(pygame.event.Event(pygame.MOUSEBUTTONDOWN, pos=(96 + int(u * 96), int(v * 96)), button=1))
        levels, info = [], {}
        for _ in range(40):
            obs, _, term, trunc, info = env.step(op.act(obs))
            levels.append(op.level)
            if op.level == MANUAL:
                break
        assert levels[0] == AUTO and levels[-1] == MANUAL and info["grabbed"]
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RETURN))
        for _ in range(80):
            obs, _, term, trunc, info = env.step(op.act(obs))
            if term or trunc:
                break
        assert op.level == END and env.at_home() and not env.holding(0) and not env.holding(1)
    finally:
        op.close()


def test_teleop_cli_records_scripted_demonstrations_with_levels(tmp_path):
    out = tmp_path / "teleop.h5"
    result = CliRunner().invoke(app, ["teleop", "--out", str(out), "--episodes", "1", "--scripted", "--cloth", "untrained",
                                      "--width", "32", "--height", "32"])  # fmt: skip
    assert result.exit_code == 0, result.output
    data = load(out)
    assert data.meta.env_kwargs["cloth"] == "untrained"
    ep = data[0]
    assert ep.commands is not None and set(ep.commands.tolist()) == {AUTO, MANUAL, END}
    assert ep.state.shape[1] == 44 and ep.pixels.shape[1:] == (32, 32, 3)
