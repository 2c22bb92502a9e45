"""StageTerminalConfig.proprio_head: a separate stage classifier on the robot's state terms, fused with the visual one."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
import torch

import stagegym  # noqa: F401
from stagegym.data import collect, load
from stagegym.wrappers.stage_terminal import ModelFileError, StageTerminalConfig, StageTerminalModel
from stagegym.wrappers.stage_terminal.model import FUSE_EPS, fuse_probabilities

torch.set_num_threads(1)
ENV = "stagegym/PushBall-v0"


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    path = tmp_path_factory.mktemp("ph") / "push.h5"
    collect(ENV, 3, 2, path, seed=40, max_steps=50, progress=False)
    return load(path)


@pytest.fixture(scope="module", params=["rf", "knn"])
def fused(request, ds):
    return StageTerminalModel(feature="hog", classifier=request.param, rf_trees=20, proprio=True, proprio_head=True).fit(ds)


def test_default_is_one_classifier(ds):
    assert StageTerminalConfig().proprio_head is False
    model = StageTerminalModel(feature="hog", classifier="rf", rf_trees=10, proprio=True).fit(ds)
    assert model.proprio_stage_head is None
    dim = model.feature.dim
    assert model.stage_head.estimator.n_features_in_ == dim + model.proprio_dim  # image and state side by side, as before


def test_config_is_validated():
    with pytest.raises(ValueError, match="needs proprio=True"):
        StageTerminalConfig(proprio_head=True)
    with pytest.raises(ValueError, match="must be True or False"):
        StageTerminalConfig(proprio=True, proprio_head="yes")


def test_fuse_probabilities_is_the_normalised_geometric_mean():
    a = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0]])
    b = np.array([[0.0, 1.0, 0.0], [0.5, 0.5, 0.0]])
    out = fuse_probabilities(a, b)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out.sum(1), 1.0)
    g = np.sqrt((a + FUSE_EPS) * (b + FUSE_EPS))
    np.testing.assert_allclose(out, g / g.sum(1, keepdims=True))
    np.testing.assert_allclose(out[0, :2], out[0, 1::-1])  # two sure, disagreeing classifiers: a tie, the third class near 0
    tie = np.sqrt((1 + FUSE_EPS) * FUSE_EPS)
    assert out[0, 2] == pytest.approx(FUSE_EPS / (2 * tie + FUSE_EPS))  # ~0.016: the class neither chose
    np.testing.assert_allclose(out[1], [0.5, 0.5, 0.0], atol=2e-3)  # agreeing ones: their answer


def test_two_heads_and_their_inputs(fused, ds):
    d = fused.proprio_dim
    assert d > 0 and fused.proprio_stage_head is not None
    assert fused.stage_head.estimator.n_features_in_ == fused.feature.dim  # visual features alone
    assert fused.proprio_stage_head.estimator.n_features_in_ == d  # state terms alone
    ep = ds.episodes[0]
    obs = {k: getattr(ep, k) for k in fused.obs_keys}
    pred = fused.predict_frames(obs, np.zeros(ep.num_frames, dtype=np.int64))
    p = pred["p_stage"]
    assert p.shape == (ep.num_frames, fused.num_stages)
    np.testing.assert_allclose(p.sum(1), 1.0)
    visual = fused.stage_head.predict_proba(fused.feature.transform({"pixels": ep.pixels}))
    state = fused.proprio_stage_head.predict_proba(ep.state[:, :d].astype(np.float64))
    np.testing.assert_allclose(p, fuse_probabilities(visual, state))
    # the progress head and the perceptual statistics still read image and state side by side
    assert pred["features"].shape[1] == fused.feature.dim + d
    # live scoring, one frame at a time, gives the batched stages
    state_ = fused.init_state(1)
    stages = []
    for t in range(ep.num_frames):
        out, state_ = fused.score({k: v[t : t + 1] for k, v in obs.items()}, state_)
        stages.append(int(out.stage[0]))
    assert stages == fused.score_episode(obs).stage.tolist() == p.argmax(1).tolist()


def test_file_round_trip(fused, ds, tmp_path):
    path = tmp_path / "fused.zip"
    fused.save(path)
    with zipfile.ZipFile(path) as z:
        assert "proprio_stage.skops" in z.namelist()
    back = StageTerminalModel.load(path)
    assert back.config.proprio_head is True and back.proprio_stage_head is not None
    ep = ds.episodes[1]
    obs = {k: getattr(ep, k) for k in fused.obs_keys}
    np.testing.assert_allclose(back.score_episode(obs).potential, fused.score_episode(obs).potential)
    # a file whose config and members disagree is refused
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w") as dst:
        for name in src.namelist():
            if name != "proprio_stage.skops":
                dst.writestr(name, src.read(name))
    with pytest.raises(ModelFileError, match="lacks proprio_stage.skops"):
        StageTerminalModel.load(bad)
