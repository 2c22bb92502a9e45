"""Demonstrations on disk (stagegym.data): format, labels, replay, errors, kill-safety, instruction images, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import gymnasium as gym
import h5py
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import stagegym  # noqa: F401
from stagegym.data import (
    DatasetError,
    DatasetMismatchError,
    check_state_layout,
    collect,
    instruction_images,
    load,
    negative_plan,
)
from stagegym.data_cli import app as demos_app

ENV = "stagegym/PushBall-v0"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """3 expert episodes + 3 negatives (knock, short, random) of Push a Ball, negatives cut at 50 steps."""
    path = tmp_path_factory.mktemp("data") / "push.h5"
    stats = collect(ENV, 3, 3, path, seed=10, max_steps=50, progress=False)
    return path, stats


@pytest.fixture(scope="module")
def ds(recorded):
    return load(recorded[0])


def test_composition_and_stats(recorded, ds):
    path, stats = recorded
    assert [ep.kind for ep in ds] == ["expert"] * 3 + ["mistake:knock", "mistake:short", "random"]
    assert stats.kinds == {"expert": 3, "mistake:knock": 1, "mistake:short": 1, "random": 1}
    assert stats.frames == ds.total_frames == sum(ep.num_steps + 1 for ep in ds)
    assert ds.complete
    assert [ep.success for ep in ds] == [True, True, True, False, False, False]
    # seeds are seed + i in recording order, unique
    assert len({ep.seed for ep in ds}) == 6 and min(ep.seed for ep in ds) == 10


def test_hdf5_layout_uses_minari_names(recorded):
    """A plain h5py reader finds Minari's names inside each episode group and the metadata at the root."""
    path, _ = recorded
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "stagegym-demos" and f.attrs["env_id"] == ENV
        assert json.loads(f.attrs["stage_names"]) == ["start_pose", "push", "retract"]
        kwargs = json.loads(f.attrs["env_kwargs"])
        assert kwargs == {"obs_mode": "pixels+state", "depth": True, "width": 64, "height": 64}
        assert (f.attrs["width"], f.attrs["height"], f.attrs["camera"]) == (64, 64, "desk_cam")
        assert f.attrs["num_episodes"] == 6 and bool(f.attrs["complete"])
        g = f["episodes/0"]
        t = g.attrs["total_steps"]
        assert g["observations/pixels"].shape == (t + 1, 64, 64, 3) and g["observations/pixels"].dtype == np.uint8
        assert g["observations/depth"].shape == (t + 1, 64, 64, 1) and g["observations/depth"].dtype == np.float32
        assert g["observations/state"].shape == (t + 1, 37)
        assert g["actions"].shape == (t, 5)
        for name in ("rewards", "terminations", "truncations", "infos/stage_completed"):
            assert g[name].shape == (t,), name
        for name in ("infos/stage", "infos/terminal"):
            assert g[name].shape == (t + 1,), name
        assert g.attrs["kind"] == "expert" and bool(g.attrs["success"])
        assert f["episodes/5"].attrs["kind"] == "random"


def test_labels_are_consistent_with_stage_events(ds):
    for ep in ds:
        steps = np.diff(ep.stage)
        assert (steps >= 0).all() and (steps <= 1).all()
        # a stage index increments exactly on the steps that report a completed stage
        np.testing.assert_array_equal(steps, (ep.stage_completed >= 0).astype(int))
        np.testing.assert_array_equal(ep.stages_done.sum(1), ep.stage)
        assert ep.terminal.sum() == (1 if ep.success else 0)
    for ep in ds.episodes[:3]:
        assert ep.terminal[-1] and ep.stage[-1] == 3 and ep.terminations[-1] and ep.rewards.sum() == 3.0
        assert (ep.stage_ends > 0).all() and (np.diff(ep.stage_ends) > 0).all()
    for ep in ds.episodes[3:]:
        assert ep.num_steps == 50 and ep.truncations[-1] and not ep.terminations.any() and ep.stage[-1] < 3
    assert ds[3].stage[-1] == 1 and ds[4].stage[-1] == 1  # knock and short fail `push`, after `start_pose`


def test_replaying_recorded_actions_reproduces_observations_and_labels(ds):
    """observations[t] is what the agent saw before actions[t], labels belong to that observation."""
    ep = ds[0]
    env = gym.make(ENV, **ds.meta.env_kwargs)
    obs, info = env.reset(seed=ep.seed)
    np.testing.assert_array_equal(obs["pixels"], ep.pixels[0])
    for t, action in enumerate(ep.actions):
        obs, reward, terminated, truncated, info = env.step(action)
        np.testing.assert_array_equal(obs["pixels"], ep.pixels[t + 1])
        np.testing.assert_array_equal(obs["depth"], ep.depth[t + 1])
        assert info["stage"] == ep.stage[t + 1] and info["is_success"] == ep.terminal[t + 1]
        assert reward == ep.rewards[t]
    assert terminated
    env.close()


def test_frames_concatenate_in_episode_order(ds):
    fr = ds.frames()
    assert set(fr.obs) == {"pixels", "depth"} and len(fr) == ds.total_frames
    first = ds[0].num_frames
    np.testing.assert_array_equal(fr.obs["pixels"][first], ds[1].pixels[0])
    assert fr.t[first] == 0 and fr.episode[first] == 1
    assert fr.stage_class(3).max() == 2 and fr.stage.max() == 3  # the done frame is in the last stage's class


def test_negative_plan_cycles_mistakes_and_random():
    assert negative_plan(["a", "b"], 5) == ["mistake:a", "mistake:b", "random", "mistake:a", "mistake:b"]
    assert negative_plan(["a", "b"], 4, random_share=0.5) == ["mistake:a", "mistake:b", "random", "random"]
    assert negative_plan([], 2) == ["random", "random"]
    with pytest.raises(ValueError, match="random_share"):
        negative_plan(["a"], 2, random_share=2.0)


def test_load_refuses_other_env_or_size_with_a_fix(recorded):
    path, _ = recorded
    with pytest.raises(DatasetMismatchError, match=r"recorded on stagegym/PushBall-v0, but stagegym/Tetris-v0 was expected.*stagegym demos collect stagegym/Tetris-v0"):
        load(path, expect_env_id="stagegym/Tetris-v0")
    with pytest.raises(DatasetMismatchError, match=r"has 64x64 images, but 96x96 .*--width 96 --height 96"):
        load(path, expect_size=(96, 96))
    assert len(load(path, expect_env_id=ENV, expect_size=(64, 64), episodes=[1, 4])) == 2


def test_state_width_is_the_envs_and_an_older_layout_is_refused(ds):
    """``state_dim`` (from the class, no env made) is what the env observes, for every registered env; a
    dataset recorded with the ABB arm's older 24 own terms (one state term fewer) is refused, saying to record again."""
    from dataclasses import replace

    from stagegym.envs.registry import env_ids, state_dim

    for env_id in env_ids():
        env = gym.make(env_id)
        assert state_dim(env_id) == env.observation_space.shape[0], env_id
        env.close()
    check_state_layout(ds)  # recorded now: accepted
    older = ds.select(range(len(ds.episodes)))
    older.episodes = [replace(ep, state=np.delete(ep.state, 24, axis=1)) for ep in ds.episodes]
    with pytest.raises(DatasetMismatchError, match=r"has 36 state terms per step, but stagegym/PushBall-v0's state observation has 37.*Record it again"):
        check_state_layout(older)


def test_load_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="stagegym demos collect"):
        load(tmp_path / "nope.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="not an HDF5 file"):
        load(bad)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_dataset("x", data=[1, 2])
    with pytest.raises(DatasetError, match="not a stagegym demonstrations file"):
        load(other)


def test_existing_output_needs_overwrite(recorded):
    with pytest.raises(FileExistsError, match="overwrite"):
        collect(ENV, 1, 0, recorded[0], progress=False)


def test_killed_collection_keeps_finished_episodes(tmp_path):
    """SIGKILL right after the second episode is flushed: both episodes load, the file says incomplete."""
    out = tmp_path / "killed.h5"
    script = textwrap.dedent(
        f"""
        import os, signal
        from stagegym.data import collect
        def kill_after_two(position, episode):
            if position == 1:
                os.kill(os.getpid(), signal.SIGKILL)
        collect({ENV!r}, 0, 5, {str(out)!r}, max_steps=12, progress=False, on_episode=kill_after_two)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    ds = load(out)
    assert not ds.complete and "did not finish" in ds.summary()
    assert [ep.kind for ep in ds] == ["mistake:knock", "mistake:short"]
    assert all(ep.num_steps == 12 and ep.pixels.shape == (13, 64, 64, 3) for ep in ds)


def test_instruction_images_are_the_stage_end_frames(ds):
    ins = instruction_images(ds)
    assert ins.images.shape == (3, 3, 64, 64, 3) and ins.stage_names == ("start_pose", "push", "retract")
    for m, ep_id in enumerate(ins.episode):
        ep = ds[int(ep_id)]
        np.testing.assert_array_equal(ins.times[m], ep.stage_ends)
        np.testing.assert_array_equal(ins.images[m], ep.pixels[ep.stage_ends])
        # the frame of each stage end is the first one labelled with that stage done
        assert all(ep.stage[t] == k + 1 and ep.stage[t - 1] == k for k, t in enumerate(ins.times[m]))


def test_instruction_spans_jitter_within_each_stage(ds):
    ins = instruction_images(ds, spans=4, jitter=0.4, seed=3)
    assert len(ins) == 12 and ins.span.tolist() == [0, 1, 2, 3] * 3
    moved = 0
    for m in range(len(ins)):
        ep = ds[int(ins.episode[m])]
        ends = ep.stage_ends
        t = ins.times[m]
        starts = np.r_[0, ends[:-1]]
        assert (t > starts).all() and (t < ep.num_frames).all() and (np.diff(t) > 0).all()
        np.testing.assert_array_equal(ins.images[m], ep.pixels[t])
        moved += int((t != ends).any())
    assert moved >= 6  # most jittered sets differ from the exact stage ends
    again = instruction_images(ds, spans=4, jitter=0.4, seed=3)
    np.testing.assert_array_equal(again.times, ins.times)


def test_cli_collect_info_instructions(tmp_path):
    root = typer.Typer()
    root.add_typer(demos_app, name="demos")
    runner = CliRunner()
    out = tmp_path / "cli.h5"
    res = runner.invoke(root, ["demos", "collect", "PushBall", "-n", "1", "-m", "1", "--out", str(out), "--max-steps", "60", "--seed", "2", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "wrote 2 episodes (expert: 1, mistake:knock: 1)" in res.output
    assert [ep.kind for ep in load(out)] == ["expert", "mistake:knock"]
    res = runner.invoke(root, ["demos", "info", str(out)])
    assert res.exit_code == 0 and "mistake:knock" in res.output and "start_pose" in res.output
    res = runner.invoke(root, ["demos", "instructions", str(out), "--out", str(tmp_path / "ins"), "--spans", "2"])
    assert res.exit_code == 0, res.output
    pngs = sorted(p.name for p in (tmp_path / "ins").glob("*.png"))
    assert pngs == ["episode000_span0.png", "episode000_span1.png"]
    import imageio.v3 as iio

    assert iio.imread(tmp_path / "ins" / pngs[0]).shape == (64, 3 * 64, 3)
    res = runner.invoke(root, ["demos", "collect", "Nope", "--out", str(tmp_path / "x.h5")])
    assert res.exit_code == 2 and "unknown env 'Nope'" in res.output
    res = runner.invoke(root, ["demos", "collect", "PushBall", "--out", str(out), "--no-progress"])
    assert res.exit_code == 2 and "--overwrite" in res.output
