"""Install layout, packaged assets, and the command line."""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
from importlib import resources

import imageio.v3 as iio
import pytest
from typer.testing import CliRunner

import stagegym
from stagegym.cli import app


def test_subpackages_import_and_assets_resolve():
    for mod in ("stagegym.sim", "stagegym.envs.abb", "stagegym.wrappers", "stagegym.baselines", "stagegym.envs_xml"):
        importlib.import_module(mod)
    xml = resources.files("stagegym.envs_xml").joinpath("abb/yumi_arm.xml")
    assert xml.is_file() and "abb_yumi_single_arm" in xml.read_text()


def test_wrappers_and_baselines_are_not_top_level_modules():
    # `baselines` is another project's name: the distribution installs one top-level package only
    dist = importlib.metadata.distribution("stagegym")
    assert dist.read_text("top_level.txt").split() == ["stagegym"]
    assert stagegym.__file__ and importlib.import_module("stagegym.baselines").__name__ == "stagegym.baselines"


def test_missing_asset_error_says_how_to_fix():
    from stagegym.sim.assets import asset_path

    with pytest.raises(FileNotFoundError, match="reinstall stagegym"):
        asset_path("abb/nope.xml")


runner = CliRunner()


def test_cli_envs_lists_ids_and_stages():
    result = runner.invoke(app, ["envs"])
    assert result.exit_code == 0
    for env_id in stagegym.env_ids():
        assert env_id in result.stdout
    for stage in ("catch", "put_down", "drag_kit", "place_nut", "start_pose", "retract"):
        assert stage in result.stdout


def test_cli_play_expert_prints_stage_events_and_writes_video(tmp_path):
    out = tmp_path / "push.mp4"
    result = runner.invoke(app, ["play", "PushBall", "--expert", "--seed", "1", "--video", str(out), "--size", "64"])
    assert result.exit_code == 0, result.stdout
    lines = [ln for ln in result.stdout.splitlines() if "done" in ln]
    assert [ln.split("stage ")[1].split()[1] for ln in lines] == ["start_pose", "push", "retract"]
    assert "success: 3/3 stages" in result.stdout
    frames = iio.imread(out, plugin="pyav") if importlib.util.find_spec("av") else iio.imread(out)
    assert frames.shape[1:] == (64, 64, 3)
    steps = int(result.stdout.split(" steps,")[0].rsplit(" ", 1)[1])
    assert frames.shape[0] == steps + 1  # the reset frame plus one per step


def test_cli_play_mistake_reports_the_failed_stage():
    result = runner.invoke(app, ["play", "stagegym/Tetris-v0", "--expert", "--mistake", "drop"])
    assert result.exit_code == 0
    assert "stopped at stage 3 (put_down)" in result.stdout


def test_cli_rejects_unknown_env():
    result = runner.invoke(app, ["play", "Cartpole"])
    assert result.exit_code != 0
    assert "unknown env 'Cartpole'" in result.output
