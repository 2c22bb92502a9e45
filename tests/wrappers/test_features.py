"""Visual features (stagegym.wrappers.features): HOG vs scikit-image, depth grid, pretrained CNN, selection, TCN."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stagegym.data import collect, load
from stagegym.wrappers.features import Feature, FrameHistory, make_feature, stack_indices
from stagegym.wrappers.features.cnn import CNNFeature
from stagegym.wrappers.features.depth import DepthFeature
from stagegym.wrappers.features.hog import HOGFeature
from stagegym.wrappers.features.select import ZScoreSelector, zscores
from stagegym.wrappers.features.tcn import TCNFeature, sample_triplets

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    path = tmp_path_factory.mktemp("feat") / "push.h5"
    collect("stagegym/PushBall-v0", 3, 1, path, seed=20, max_steps=50, progress=False)
    return load(path)


@pytest.fixture(scope="module")
def frames(ds):
    return ds.frames()


# ------------------------------------------------------------------ HOG
@pytest.mark.parametrize("norm", ["L1", "L2-Hys"])
def test_hog_equals_scikit_image(frames, norm):
    from skimage.feature import hog

    rng = np.random.default_rng(0)
    imgs = np.concatenate([frames.obs["pixels"][::25], rng.integers(0, 256, (3, 64, 64, 3), dtype=np.uint8)])
    for ppc, cpb in [((8, 8), (2, 2)), ((7, 9), (3, 2))]:
        feat = HOGFeature(pixels_per_cell=ppc, cells_per_block=cpb, block_norm=norm)
        ours = feat.transform({"pixels": imgs})
        ref = np.stack([hog(im, pixels_per_cell=ppc, cells_per_block=cpb, block_norm=norm, channel_axis=-1) for im in imgs])
        assert ours.shape == ref.shape and ours.dtype == np.float32
        np.testing.assert_allclose(ours, ref, atol=1e-5)  # float32; a wrong bin would be off by > 1e-3
    assert HOGFeature().transform({"pixels": imgs[:1]}).shape == (1, 7 * 7 * 2 * 2 * 9)


def test_hog_blocks_are_l1_normalised_and_contrast_invariant(frames):
    feat = HOGFeature(block_norm="L1")
    img = frames.obs["pixels"][5:6]
    f = feat.transform({"pixels": img}).reshape(7, 7, 36)
    sums = np.abs(f).sum(-1)
    assert np.allclose(sums[sums > 0.5], 1.0, atol=1e-4)  # every block with gradients sums to 1
    half = (img.astype(np.float64) * 0.5).astype(np.uint8)  # lower contrast: same edges, half the gradients
    g = feat.transform({"pixels": half}).reshape(7, 7, 36)
    assert np.abs(f - g).mean() < 0.2 * np.abs(f).mean()


def test_hog_rejects_too_small_images():
    with pytest.raises(ValueError, match="too small"):
        HOGFeature(pixels_per_cell=(16, 16), cells_per_block=(3, 3)).transform({"pixels": np.zeros((1, 32, 32, 3), np.uint8)})


# ------------------------------------------------------------------ depth
def test_depth_samples_the_fixed_grid():
    rows, cols = np.meshgrid(np.arange(64), np.arange(64), indexing="ij")
    depth = ((rows * 100 + cols) / 10000.0).astype(np.float32)[None, ..., None]  # value encodes its pixel
    feat = DepthFeature(grid=(4, 8))
    out = feat.transform({"depth": depth})
    assert out.shape == (1, 32) and feat.dim == 32
    r = np.array([8, 24, 40, 56])
    c = np.array([4, 12, 20, 28, 36, 44, 52, 60])
    np.testing.assert_allclose(out[0], ((r[:, None] * 100 + c[None, :]) / 10000.0).ravel(), atol=1e-7)
    mean = DepthFeature(grid=(4, 8), pool="mean").transform({"depth": depth})
    np.testing.assert_allclose(mean[0].reshape(4, 8), depth[0, ..., 0].reshape(4, 16, 8, 8).mean(axis=(1, 3)), atol=1e-6)


def test_depth_feature_reads_recorded_depth_and_needs_it(frames):
    with pytest.raises(KeyError, match="depth=True"):
        DepthFeature().transform({"pixels": frames.obs["pixels"][:2]})
    feat = DepthFeature(grid=(12, 12), max_depth=2.0)
    f = feat.transform(frames.obs)
    rows, cols = feat.locations(64, 64)
    expected = np.minimum(frames.obs["depth"][:, rows[:, None], cols[None, :], 0], 2.0).reshape(len(f), -1)
    np.testing.assert_array_equal(f, expected)
    assert f.max() == 2.0 and 0.3 < f.min() < 2.0  # clipped far plane, the desk and arm nearer


# ------------------------------------------------------------------ CNN
def test_cnn_bundled_imagenet_weights_recognise_a_cat():
    """Offline ImageNet weights: skimage's cat photo lands in the ImageNet cat classes 281-285."""
    import skimage.data

    feat = CNNFeature(input_size=112)
    probs = feat.classify(skimage.data.chelsea()[None])
    assert 281 <= int(probs.argmax()) <= 285 and probs[0, 281:286].sum() > 0.8


def test_cnn_features_batched_and_user_weights(frames, tmp_path):
    imgs = frames.obs["pixels"][:6]
    big = CNNFeature(input_size=64, batch_size=64).transform({"pixels": imgs})
    small = CNNFeature(input_size=64, batch_size=2).transform({"pixels": imgs})
    assert big.shape == (6, 1280) and big.dtype == np.float32
    np.testing.assert_allclose(big, small, atol=1e-4)
    ref = CNNFeature(input_size=64)
    path = tmp_path / "mine.pt"
    torch.save(ref.net.state_dict(), path)
    np.testing.assert_allclose(CNNFeature(weights=str(path), input_size=64).transform({"pixels": imgs}), big, atol=1e-5)
    with pytest.raises(FileNotFoundError, match="no CNN weights"):
        CNNFeature(weights=str(tmp_path / "none.pt")).net
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="not a loadable state dict"):
        CNNFeature(weights=str(tmp_path / "junk.pt")).net


class _Payload:
    """An object whose unpickling would run code: weights_only loading must refuse it."""

    def __reduce__(self):
        return (print, ("pickle ran code",))


def test_cnn_user_weights_never_unpickle_code(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    torch.save({"_conv_stem.weight": _Payload()}, path)
    with pytest.raises(ValueError, match="not a loadable state dict"):
        CNNFeature(weights=str(path)).net
    assert "pickle ran code" not in capsys.readouterr().out


# ------------------------------------------------------------------ selection
def test_zscore_selection_keeps_features_discriminative_for_every_class():
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(3), 200)
    x = rng.normal(size=(600, 50))
    # features 7 and 11 tell every class from the rest (distinct class means), the other 48 are noise
    x[:, 7] = np.array([0.0, 1.0, 3.0])[y] + 0.1 * rng.normal(size=600)
    x[:, 11] = np.array([3.0, 0.0, 1.0])[y] + 0.1 * rng.normal(size=600)
    classes, z = zscores(x, y)
    assert classes.tolist() == [0, 1, 2] and z.shape == (3, 50)
    sel = ZScoreSelector(k=3, min_features=2).fit(x, y)
    assert sel.kept.tolist() == [7, 11] and sel.k_used == 3
    assert sel.transform(x).shape == (600, 2)
    # too small an intersection: k doubles until enough features are in every top-k
    grown = ZScoreSelector(k=1, min_features=2).fit(x, y)
    assert grown.kept.tolist() == [7, 11] and grown.k_used == 2
    top = np.argsort(-z, axis=1)[:, : grown.k_used]
    assert all(set(grown.kept) <= set(row) for row in top)
    again = ZScoreSelector.from_arrays(sel.to_arrays("s."), "s.")
    assert again.kept.tolist() == [7, 11]


# ------------------------------------------------------------------ stacks and TCN
def test_stack_indices_and_online_history_agree():
    episodes = np.array([0, 0, 0, 1, 1, 1, 1])
    idx = stack_indices(episodes, 3)
    assert idx.tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 3, 3], [3, 3, 4], [3, 4, 5], [4, 5, 6]]
    frames = np.arange(7)[:, None] * np.ones((1, 2))
    hist = FrameHistory(3, {"x": ((2,), np.float64)})
    state, online = hist.init_state(1), []
    for i in range(3):
        stacks, state = hist.push({"x": frames[i : i + 1]}, state)
        online.append(stacks["x"][0])
    state = hist.init_state(1)  # a new episode
    for i in range(3, 7):
        prev, kept = state, {k: v.copy() for k, v in state.items()}
        stacks, state = hist.push({"x": frames[i : i + 1]}, prev)
        online.append(stacks["x"][0])
        assert all(np.array_equal(prev[k], kept[k]) for k in kept)  # push is pure
    np.testing.assert_array_equal(np.stack(online), frames[idx])
    # two episodes of different ages in one batch: each row continues its own episode
    two = {k: np.concatenate([a, b]) for (k, a), b in zip(hist.init_state(1).items(), state.values())}
    stacks, _ = hist.push({"x": np.stack([frames[0], frames[6]])}, two)
    np.testing.assert_array_equal(stacks["x"][0], frames[[0, 0, 0]])
    np.testing.assert_array_equal(stacks["x"][1], frames[[5, 6, 6]])


def test_triplets_respect_the_window():
    episodes = np.repeat([0, 1, 2], [30, 40, 5])  # the 5-frame episode is too short and never used
    trip = sample_triplets(episodes, 500, window=3, rng=np.random.default_rng(0))
    a, p, n = trip.T
    assert (episodes[a] == episodes[p]).all() and (episodes[a] == episodes[n]).all()
    assert ((np.abs(p - a) <= 3) & (p != a)).all() and (np.abs(n - a) > 3).all()
    assert not (episodes[a] == 2).any()
    with pytest.raises(ValueError, match="at least 8 frames"):
        sample_triplets(np.zeros(5, int), 4, window=3, rng=np.random.default_rng(0))


def test_tcn_learns_time_contrast_and_round_trips(frames, tmp_path):
    tcn = TCNFeature(steps=60, batch=16, window=3, margin=0.2, seed=0)
    with pytest.raises(RuntimeError, match="before fit"):
        tcn.transform({"pixels": np.zeros((1, 5, 64, 64, 3), np.uint8)})
    train = frames.episode < 3
    obs_train = {"pixels": frames.obs["pixels"][train]}
    tcn.fit(obs_train, episodes=frames.episode[train])
    assert np.mean(tcn.losses[-10:]) < np.mean(tcn.losses[:10])
    # on an unseen episode, stacks 1 step apart embed closer than stacks 20 steps apart
    held = ~train
    emb = tcn.transform_sequence({"pixels": frames.obs["pixels"][held]}, frames.episode[held])
    assert emb.shape == (held.sum(), 32) and np.allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    near = np.linalg.norm(emb[1:] - emb[:-1], axis=1).mean()
    far = np.linalg.norm(emb[20:] - emb[:-20], axis=1).mean()
    assert near < far
    path = tmp_path / "tcn.safetensors"
    tcn.save(path)
    again = Feature.load(path)
    assert isinstance(again, TCNFeature) and again.config() == tcn.config()
    np.testing.assert_allclose(again.transform_sequence({"pixels": frames.obs["pixels"][held]}, frames.episode[held]), emb, atol=1e-6)


def test_feature_registry_and_files(tmp_path):
    with pytest.raises(KeyError, match="unknown feature 'sift'"):
        make_feature("sift")
    with pytest.raises(TypeError, match="feature 'hog'"):
        make_feature("hog", cell=3)
    feat = make_feature("hog", orientations=6, block_norm="L2-Hys")
    feat.save(tmp_path / "hog.safetensors")
    again = Feature.load(tmp_path / "hog.safetensors")
    assert isinstance(again, HOGFeature) and again.config() == feat.config()
    (tmp_path / "bad.safetensors").write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a readable safetensors"):
        Feature.load(tmp_path / "bad.safetensors")
