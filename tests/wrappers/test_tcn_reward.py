"""The tcn reward plugin (wrappers/tcn.py) and the one TCN triplet sampler it trains with."""

from __future__ import annotations

import json
import zipfile
from functools import partial

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

import stagegym  # noqa: F401
from stagegym.contracts import copy_state, states_equal, tile_state
from stagegym.data import record_rollouts
from stagegym.wrappers.base import LearnedReward, load_reward_plugin, make_reward
from stagegym.wrappers.features.tcn import sample_triplets
from stagegym.wrappers.model_file import ModelFileError
from stagegym.wrappers.tcn import FILE_FORMAT, TCNRewardConfig, TCNRewardModel, plugin

torch.set_num_threads(1)
ENV = "stagegym/PushBall-v0"
PIXELS = partial(gym.make, ENV, obs_mode="pixels+state", width=64, height=64)


@pytest.fixture(scope="module")
def demos():
    return record_rollouts(PIXELS, 4, seed=0, noise=0.1)


@pytest.fixture(scope="module")
def model(demos):
    return TCNRewardModel(TCNRewardConfig(steps=80, seed=0)).fit(demos)


@pytest.fixture(scope="module")
def saved(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("tcn") / "tcn.zip"
    model.save(path)
    return path


@pytest.fixture(scope="module")
def held_out():
    """An expert episode of a seed the model never saw."""
    return record_rollouts(PIXELS, 1, seed=500, noise=0.0)[0]


def _score_episode(model: TCNRewardModel, frames: np.ndarray) -> np.ndarray:
    """Rewards of an episode's frames scored in order from a fresh state, one call per frame (as the wrapper does)."""
    state = model.init_state(1)
    out = []
    for frame in frames:
        res, state = model.score({"pixels": frame[None]}, state)
        out.append(res.reward[0])
    return np.array(out)


def test_fit_declares_what_it_needs(model, demos):
    assert model.env_id == ENV and model.horizon == round(np.mean([ep.num_steps for ep in demos]))
    assert model.env_kwargs() == {"width": 64, "height": 64, "camera": "desk_cam"}
    assert model.obs_keys == ("pixels",) and model.reference.shape == (50, 32)
    assert np.mean(model.losses[-10:]) < np.mean(model.losses[:10])
    assert model.init_state(3)["t"].tolist() == [0, 0, 0]


def test_score_is_pure_and_batches(model, held_out):
    frames = held_out.pixels[:4]
    state = {"t": np.array([0, 5, 17, 200])}
    before = copy_state(state)
    out1, new1 = model.score({"pixels": frames}, state)
    out2, new2 = model.score({"pixels": frames}, state)
    assert states_equal(state, before), "score mutated the state"
    assert np.array_equal(out1.reward, out2.reward) and states_equal(new1, new2)
    assert new1["t"].tolist() == [1, 6, 18, 201]
    # a batch scores as its episodes one at a time
    one = [model.score({"pixels": frames[i : i + 1]}, {"t": state["t"][i : i + 1]})[0].reward[0] for i in range(4)]
    np.testing.assert_allclose(out1.reward, one, rtol=1e-5, atol=1e-6)
    # a planner's K copies of the live state all score alike
    tiled, _ = model.score({"pixels": np.repeat(frames[:1], 3, axis=0)}, tile_state({"t": np.array([5])}, 3))
    assert np.all(tiled.reward == tiled.reward[0])
    with pytest.raises(ValueError, match="one per episode"):
        model.score({"pixels": frames}, model.init_state(2))


def test_expert_frames_at_their_progress_beat_shuffled_frames(model, held_out):
    """The reward tracks progress: a held-out demonstration in order scores higher than its frames shuffled."""
    ordered = _score_episode(model, held_out.pixels).mean()
    rng = np.random.default_rng(0)
    shuffled = np.mean([_score_episode(model, held_out.pixels[rng.permutation(held_out.num_frames)]).mean() for _ in range(3)])
    assert ordered > shuffled + 0.1, (ordered, shuffled)
    reversed_ = _score_episode(model, held_out.pixels[::-1]).mean()
    assert ordered > reversed_ + 0.1, (ordered, reversed_)


def test_save_load_round_trip_gives_identical_scores(model, saved, held_out):
    loaded = TCNRewardModel.load(saved)
    assert loaded.config == model.config and loaded.horizon == model.horizon and loaded.fitted_on == model.fitted_on
    np.testing.assert_array_equal(_score_episode(loaded, held_out.pixels), _score_episode(model, held_out.pixels))
    doc, _ = _members(saved)
    assert doc["format"] == FILE_FORMAT and doc["fitted_on"]["env_id"] == ENV


def _members(path) -> tuple[dict, dict[str, np.ndarray]]:
    with zipfile.ZipFile(path) as z:
        return json.loads(z.read("model.json")), st_load(z.read("arrays.safetensors"))


def test_wrong_or_corrupt_files_give_clear_errors(saved, tmp_path):
    with pytest.raises(FileNotFoundError, match="stagegym rewards fit tcn"):
        TCNRewardModel.load(tmp_path / "missing.zip")
    data = saved.read_bytes()
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    for path in (truncated, garbage):
        with pytest.raises(ModelFileError, match="not a stagegym-tcn-reward file"):
            TCNRewardModel.load(path)
    foreign = tmp_path / "foreign.zip"
    with zipfile.ZipFile(foreign, "w") as z:
        z.writestr("model.json", json.dumps({"format": "something-else", "version": 1}))
        z.writestr("arrays.safetensors", b"")
    with pytest.raises(ModelFileError, match="not 'stagegym-tcn-reward'"):
        TCNRewardModel.load(foreign)

    doc, arrays = _members(saved)

    def rewrite(name: str, arrays=arrays, **changes) -> object:
        path = tmp_path / f"{name}.zip"
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("model.json", json.dumps({**doc, **changes}))
            z.writestr("arrays.safetensors", st_save(arrays))
        return path

    with pytest.raises(ModelFileError, match="version 99"):
        TCNRewardModel.load(rewrite("future", version=99))
    with pytest.raises(ModelFileError, match="horizon must be a positive int"):
        TCNRewardModel.load(rewrite("horizon", horizon=-3))
    with pytest.raises(ModelFileError, match=r"model.json.config has unknown fields \['evil'\]"):
        TCNRewardModel.load(rewrite("config", config={**doc["config"], "evil": 1}))
    with pytest.raises(ModelFileError, match="bins"):
        TCNRewardModel.load(rewrite("bins", config={**doc["config"], "bins": 1}))
    with pytest.raises(ModelFileError, match="reference must be finite float32 of shape"):
        TCNRewardModel.load(rewrite("reference", arrays={**arrays, "reference": arrays["reference"][:10]}))
    bad_weights = {k: (v[..., :1] if k.endswith("0.weight") else v) for k, v in arrays.items()}
    with pytest.raises(ModelFileError, match="encoder weights do not fit"):
        TCNRewardModel.load(rewrite("weights", arrays=bad_weights))


def test_plugin_wraps_envs_and_declares_env_kwargs(model, saved):
    assert load_reward_plugin("tcn") is plugin and plugin.model is TCNRewardModel and plugin.config is TCNRewardConfig
    assert plugin.required_env_kwargs(model_path=saved) == {"width": 64, "height": 64, "camera": "desk_cam"}
    with pytest.raises(ValueError, match="model_path"):
        make_reward("tcn", gym.make(ENV))
    # a state env gets its frames from the observation camera: the same rewards as a pixel env's
    rewards = {}
    for mode in ("state", "pixels+state"):
        env = make_reward("tcn", gym.make(ENV, obs_mode=mode), model_path=saved)
        assert isinstance(env, LearnedReward)
        env.reset(seed=7)
        actions = np.random.default_rng(1).uniform(-1, 1, (5, 5)).astype(np.float32)
        out = []
        for a in actions:
            _, r, _, _, info = env.step(a)
            assert "env_reward" in info
            out.append(r)
        assert env.reward_state["t"].tolist() == [6]  # the reset frame and five steps
        rewards[mode] = out
    np.testing.assert_allclose(rewards["state"], rewards["pixels+state"], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="width=64"):
        make_reward("tcn", gym.make(ENV, width=32, height=32), model_path=saved)
    with pytest.raises(ValueError, match="fitted on stagegym/PushBall-v0"):
        make_reward("tcn", gym.make("stagegym/Tetris-v0"), model_path=saved)


def test_fit_needs_expert_frames():
    no_pixels = record_rollouts(partial(gym.make, ENV), 1, seed=0, pixels=False)
    with pytest.raises(ValueError, match="pixels=True"):
        TCNRewardModel(TCNRewardConfig(steps=1)).fit(no_pixels)
    randoms = record_rollouts(PIXELS, ["random"], seed=0, max_steps=20)
    with pytest.raises(ValueError, match="successful expert episodes"):
        TCNRewardModel(TCNRewardConfig(steps=1)).fit(randoms)
    with pytest.raises(RuntimeError, match="not fitted"):
        TCNRewardModel().score({"pixels": np.zeros((1, 64, 64, 3), np.uint8)}, {"t": np.zeros(1, np.int64)})


# ---------------------------------------------------------------------------------------------- the sampler
EPISODES = np.repeat([0, 1, 2], [30, 40, 5])  # the 5-frame episode is too short for window 3


def test_sampler_positives_in_the_window_negatives_outside_same_episode():
    a, p, n = sample_triplets(EPISODES, 800, window=3, rng=np.random.default_rng(0)).T
    assert (EPISODES[a] == EPISODES[p]).all() and (EPISODES[a] == EPISODES[n]).all()
    assert ((np.abs(p - a) <= 3) & (p != a)).all() and (np.abs(n - a) > 3).all()
    assert not (EPISODES[a] == 2).any()
    assert set(np.abs(p - a)) == {1, 2, 3}  # the whole window is used


def test_sampler_cross_episode_positives_match_progress():
    rng = np.random.default_rng(0)
    a, p, n = sample_triplets(EPISODES, 400, window=3, rng=rng, cross_episode=1.0).T
    assert (EPISODES[a] != EPISODES[p]).all() and (EPISODES[a] == EPISODES[n]).all() and (np.abs(n - a) > 3).all()
    assert not (EPISODES[p] == 2).any()  # short episodes give no positives either
    starts, lengths = np.array([0, 30]), np.array([30, 40])
    progress = lambda i: (i - starts[EPISODES[i]]) / (lengths[EPISODES[i]] - 1)  # noqa: E731
    assert np.abs(progress(a) - progress(p)).max() <= 0.5 / 29 + 1e-9  # the nearest frame of the other episode
    half = sample_triplets(EPISODES, 2000, window=3, rng=rng, cross_episode=0.5)
    share = float(np.mean(EPISODES[half[:, 0]] != EPISODES[half[:, 1]]))
    assert 0.45 < share < 0.55
    # with one usable episode, there is no other to take positives from
    alone = sample_triplets(np.zeros(30, int), 50, window=3, rng=rng, cross_episode=1.0)
    assert (np.abs(alone[:, 1] - alone[:, 0]) <= 3).all()
    with pytest.raises(ValueError, match="cross_episode"):
        sample_triplets(EPISODES, 4, window=3, rng=rng, cross_episode=1.5)
