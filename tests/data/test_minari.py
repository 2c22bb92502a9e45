"""Minari datasets (stagegym.data.minari_io): Minari's own reader opens what stagegym writes, the env comes
back from the dataset, and every consumer of demonstrations (demos info, rewards fit, the imitation
baselines) takes a Minari dataset as well as the HDF5 file, through the one Dataset type."""

from __future__ import annotations

import json
from functools import partial

import gymnasium as gym
import minari
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import stagegym  # noqa: F401
from stagegym.baselines.bc import BCAgent, expert_demos
from stagegym.contracts import Budget
from stagegym.data import DatasetError, DatasetMismatchError, collect, load, read_seed_ranges
from stagegym.data.minari_io import dataset_id, default_kind, export, load_minari
from stagegym.data_cli import app as demos_app
from stagegym.rewards_cli import app as rewards_app

ENV = "stagegym/PushBall-v0"
MIXED = "stagegym/PushBall/mixed-v0"


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    """A private Minari datasets folder (Minari reads $MINARI_DATASETS_PATH on every call)."""
    root = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    yield root
    mp.undo()


@pytest.fixture(scope="module")
def h5(tmp_path_factory):
    """2 expert episodes + 3 negatives (knock, short, random) of Push a Ball as HDF5, negatives cut at 40 steps."""
    path = tmp_path_factory.mktemp("h5") / "push.h5"
    collect(ENV, 2, 3, path, seed=10, max_steps=40, progress=False)
    return path


@pytest.fixture(scope="module")
def exported(h5, minari_root):
    return export(load(h5))


def test_ids_follow_minari_naming():
    assert dataset_id(ENV, "expert") == "stagegym/PushBall/expert-v0"
    assert dataset_id("stagegym/KitAssembly-v0", "mixed") == "stagegym/KitAssembly/mixed-v0"
    assert default_kind(["expert", "expert"]) == "expert"
    assert default_kind(["expert", "random"]) == "mixed" and default_kind([]) == "mixed"
    minari.dataset.minari_dataset.parse_dataset_id(dataset_id(ENV, "expert"))  # Minari accepts it


def test_minari_opens_the_export_with_spaces_and_infos(h5, exported, minari_root):
    assert exported == minari_root / MIXED
    assert (exported / "data" / "main_data.hdf5").is_file() and (exported / "data" / "metadata.json").is_file()
    ours = load(h5)
    mds = minari.load_dataset(MIXED)
    assert mds.total_episodes == 5 and mds.total_steps == sum(ep.num_steps for ep in ours)
    env = gym.make(ENV, obs_mode="pixels+state", depth=True, width=64, height=64)
    assert mds.observation_space == env.observation_space and mds.action_space == env.action_space
    env.close()
    for ep, data in zip(ours, mds.iterate_episodes()):
        t = ep.num_steps
        assert data.observations["pixels"].shape == (t + 1, 64, 64, 3) and data.actions.shape == (t, 5)
        # lossless: the exact frames a reward is fitted on, not JPEG
        np.testing.assert_array_equal(data.observations["pixels"], ep.pixels)
        np.testing.assert_array_equal(data.observations["state"], ep.state)
        # ground truth under the env's own info keys, one per observation (the reset's first)
        np.testing.assert_array_equal(data.infos["stage"], ep.stage)
        np.testing.assert_array_equal(data.infos["is_success"], ep.terminal)
        np.testing.assert_array_equal(data.infos["stages_done"], ep.stages_done)
        assert data.infos["stage_completed"][0] == -1 and len(data.infos["stage_completed"]) == t + 1
        np.testing.assert_array_equal(data.infos["stage_completed"][1:], ep.stage_completed)
        np.testing.assert_allclose(data.infos["potential"], ep.potential)
    metas = list(mds.storage.get_episode_metadata(range(5)))
    assert [m["kind"] for m in metas] == ["expert", "expert", "mistake:knock", "mistake:short", "random"]
    assert [m["seed"] for m in metas] == [ep.seed for ep in ours]
    meta = json.loads((exported / "data" / "metadata.json").read_text())
    assert meta["stagegym"]["env_id"] == ENV and meta["stagegym"]["complete"] is True and meta["jpeg_encoding"] is False


def test_recover_environment_replays_the_recorded_episode(exported, minari_root):
    """The env spec holds the recording kwargs: the rebuilt env, reset with an episode's seed and fed its
    actions, reproduces its observations and stage labels."""
    mds = minari.load_dataset(MIXED)
    env = mds.recover_environment()
    assert env.spec.id == ENV and env.spec.kwargs["obs_mode"] == "pixels+state" and env.spec.kwargs["depth"] is True
    seed = next(iter(mds.storage.get_episode_metadata([0])))["seed"]
    data = next(iter(mds.iterate_episodes([0])))
    obs, info = env.reset(seed=seed)
    states, stages = [obs["state"]], [info["stage"]]
    for a in data.actions:
        obs, _, terminated, truncated, info = env.step(a)
        states.append(obs["state"])
        stages.append(info["stage"])
    env.close()
    np.testing.assert_allclose(np.stack(states), data.observations["state"], atol=1e-6)
    assert stages == data.infos["stage"].tolist() and stages[-1] == 3


def test_round_trip_is_the_same_dataset(h5, exported):
    ours, back = load(h5), load(exported)
    assert back.meta == ours.meta and back.complete and back.extra["minari_id"] == MIXED
    assert load(f"minari:{MIXED}").summary() == back.summary()
    assert load(exported / "data").meta == ours.meta  # the data/ folder itself is accepted too
    for a, b in zip(ours, back):
        assert (a.id, a.kind, a.seed, a.success, a.noise) == (b.id, b.kind, b.seed, b.success, b.noise)
        for name in ("pixels", "depth", "state", "actions", "rewards", "terminations", "truncations", "stage", "terminal",
                     "stage_completed", "stages_done", "potential"):  # fmt: skip
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert read_seed_ranges(exported) == read_seed_ranges(h5) == ours.seed_ranges and len(ours.seed_ranges[0]) == 2
    assert [ep.seed for ep in load(exported, episodes=[4, 0])] == [ours[4].seed, ours[0].seed]


def test_collect_writes_minari_directly_and_cli(tmp_path, minari_root):
    root = CliRunner()
    app = typer.Typer()
    app.add_typer(demos_app, name="demos")
    res = root.invoke(app, ["demos", "collect", ENV, "-n", "1", "-m", "0", "--format", "minari", "--out", str(tmp_path), "--no-progress"])
    assert res.exit_code == 0, res.output
    folder = tmp_path / "stagegym/PushBall/expert-v0"
    ds = load(folder)
    assert [ep.kind for ep in ds] == ["expert"] and ds.episodes[0].success and ds.complete
    mds = minari.MinariDataset(folder / "data")
    assert mds.id == "stagegym/PushBall/expert-v0" and mds.total_episodes == 1
    res = root.invoke(app, ["demos", "info", str(folder)])
    assert res.exit_code == 0 and "1 episodes (expert: 1)" in res.output
    # the same id again needs --overwrite
    res = root.invoke(app, ["demos", "collect", ENV, "-n", "1", "-m", "0", "--format", "minari", "--out", str(tmp_path), "--no-progress"])
    assert res.exit_code == 2 and "--overwrite" in res.output
    res = root.invoke(app, ["demos", "collect", ENV, "-n", "1", "--no-progress"])
    assert res.exit_code == 2 and "--out DATA.h5" in res.output
    res = root.invoke(app, ["demos", "collect", ENV, "-n", "1", "--format", "zarr", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "'hdf5' or 'minari'" in res.output


def test_cli_export(h5, tmp_path):
    app = typer.Typer()
    app.add_typer(demos_app, name="demos")
    res = CliRunner().invoke(app, ["demos", "export", str(h5), "--out", str(tmp_path), "--minari-id", "stagegym/PushBall/small-v1"])
    assert res.exit_code == 0, res.output
    assert "stagegym/PushBall/small-v1" in res.output
    assert minari.MinariDataset(tmp_path / "stagegym/PushBall/small-v1/data").total_episodes == 5
    res = CliRunner().invoke(app, ["demos", "export", str(h5), "--out", str(tmp_path), "--minari-id", "bad id!"])
    assert res.exit_code == 2 and "Malformed dataset ID" in " ".join(res.output.replace("│", " ").split())


def test_errors_name_the_fix(exported, tmp_path, minari_root):
    with pytest.raises(DatasetMismatchError, match="was recorded on stagegym/PushBall-v0, but stagegym/Tetris-v0"):
        load(exported, expect_env_id="stagegym/Tetris-v0")
    with pytest.raises(DatasetMismatchError, match="64x64 images, but 96x96"):
        load(exported, expect_size=(96, 96))
    with pytest.raises(FileNotFoundError, match="no Minari dataset 'stagegym/Nope/expert-v0'.*--format minari"):
        load("minari:stagegym/Nope/expert-v0")
    with pytest.raises(DatasetError, match="asked for positions"):
        load(exported, episodes=[7])
    # a Minari dataset someone else wrote has no stage labels: refused, saying how to make one
    other = tmp_path / "other"
    (other / "data").mkdir(parents=True)
    src = json.loads((exported / "data" / "metadata.json").read_text())
    del src["stagegym"]
    (other / "data" / "metadata.json").write_text(json.dumps(src))
    (other / "data" / "main_data.hdf5").write_bytes((exported / "data" / "main_data.hdf5").read_bytes())
    with pytest.raises(DatasetError, match="not written by stagegym.*--format minari"):
        load_minari(other)
    plain = tmp_path / "plain"
    plain.mkdir()
    with pytest.raises(DatasetError, match="folder but not a Minari dataset"):
        load(plain)
    with pytest.raises(FileExistsError, match="--overwrite"):
        export(load(exported))


def test_rewards_fit_on_minari_equals_fit_on_hdf5(h5, exported, tmp_path):
    """One dataset type in memory: the same episodes through either format fit the same model."""
    from stagegym.wrappers.stage_terminal import StageTerminalModel

    app = typer.Typer()
    app.add_typer(rewards_app, name="rewards")
    models = {}
    for name, data in (("h5", h5), ("minari", exported)):
        out = tmp_path / f"{name}.zip"
        res = CliRunner().invoke(app, ["rewards", "fit", "stage-terminal", "--data", str(data), "--feature", "hog", "--classifier", "knn",
                                       "--out", str(out)])  # fmt: skip
        assert res.exit_code == 0, res.output
        models[name] = StageTerminalModel.load(out)
    assert models["h5"].train_seeds == models["minari"].train_seeds == load(h5).seed_ranges
    frames = load(h5).frames(("pixels",)).obs["pixels"][:40]
    a = models["h5"].score({"pixels": frames}, models["h5"].init_state(len(frames)))[0]
    b = models["minari"].score({"pixels": frames}, models["minari"].init_state(len(frames)))[0]
    np.testing.assert_array_equal(a.stage, b.stage)
    np.testing.assert_allclose(a.reward, b.reward)


def test_bc_clones_a_minari_dataset(exported):
    push = partial(gym.make, ENV)
    demos = expert_demos(push, 5, seed=0, noise=0.0, data=str(exported))
    assert [ep.kind for ep in demos] == ["expert", "expert"]  # the dataset's successful experts, not 5 new ones
    agent = BCAgent(epochs=2, data=str(exported))
    agent.learn(push, budget=Budget(), seed=0)
    assert agent.stats["demos"] == 2 and agent.stats["demo_steps"] == sum(ep.num_steps for ep in demos)
    env = push()
    obs, _ = env.reset(seed=0)
    assert agent.policy(env)(obs).shape == (5,)
    env.close()
    with pytest.raises(DatasetMismatchError, match="recorded on stagegym/PushBall-v0, but stagegym/Tetris-v0"):
        BCAgent(epochs=1, data=str(exported)).learn(partial(gym.make, "stagegym/Tetris-v0"), budget=Budget(), seed=0)
