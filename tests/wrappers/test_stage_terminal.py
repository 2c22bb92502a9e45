"""The stage-terminal reward (stagegym.wrappers.stage_terminal): classifiers, reward, files, wrapper, evaluation, CLI."""

from __future__ import annotations

import io
import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

import stagegym  # noqa: F401
from stagegym.data import collect, load
from stagegym.rewards_cli import app as rewards_app
from stagegym.wrappers import LearnedReward, available_rewards, make_reward
from stagegym.wrappers.stage_terminal import (
    ClassifierHead,
    ModelFileError,
    SiameseTerminal,
    StageFilter,
    StageTerminalConfig,
    StageTerminalModel,
    cross_validate,
    episode_folds,
    make_stage_terminal,
    paper_table,
)

torch.set_num_threads(1)
ENV = "stagegym/PushBall-v0"


@pytest.fixture(scope="module")
def data_path(tmp_path_factory):
    """4 expert episodes + 3 negatives (knock, short, random; cut at 60 steps) of Push a Ball."""
    path = tmp_path_factory.mktemp("st") / "push.h5"
    collect(ENV, 4, 3, path, seed=30, max_steps=60, progress=False)
    return path


@pytest.fixture(scope="module")
def ds(data_path):
    return load(data_path)


@pytest.fixture(scope="module")
def model(ds):
    return StageTerminalModel(feature="depth", classifier="rf", rf_trees=30).fit(ds)


@pytest.fixture(scope="module")
def model_path(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "depth_rf.zip"
    model.save(path)
    return path


def _obs(ep):
    return {"pixels": ep.pixels, "depth": ep.depth}


# ------------------------------------------------------------------ classifiers
@pytest.mark.parametrize("kind", ["rf", "knn", "svm"])
def test_fast_classifiers_match_scikit_learn(kind, ds):
    """The numpy fast paths (forest traversal, brute-force KNN) give scikit-learn's probabilities."""
    from stagegym.wrappers.features.depth import DepthFeature

    fr = ds.frames()
    x = DepthFeature().transform(fr.obs).astype(np.float64)
    y = fr.stage_class(3)
    cfg = StageTerminalConfig(feature="depth", classifier=kind, rf_trees=20)
    head = ClassifierHead.fit(kind, x[::2], y[::2], 3, cfg)
    ours = head.predict_proba(x[1::2])
    assert ours.shape == (len(x[1::2]), 3) and np.allclose(ours.sum(1), 1.0)
    if kind == "svm":  # not probabilistic: a softmax of the aggregated one-vs-one votes
        np.testing.assert_array_equal(ours.argmax(1), head.estimator.decision_function(x[1::2]).argmax(1))
        assert (ours.argmax(1) == head.estimator.predict(x[1::2])).mean() > 0.95  # differs on vote ties only
    else:
        np.testing.assert_allclose(ours, head.estimator.predict_proba(x[1::2]), atol=1e-9)
    one = head.predict_proba(x[1:2])
    np.testing.assert_allclose(one, ours[:1], atol=1e-12)


def test_classes_missing_from_training_get_zero_probability():
    cfg = StageTerminalConfig(feature="depth", classifier="rf", rf_trees=5)
    x = np.random.default_rng(0).normal(size=(40, 4))
    head = ClassifierHead.fit("rf", x, np.repeat([0, 2], 20), 4, cfg)
    p = head.predict_proba(x)
    assert p.shape == (40, 4) and (p[:, [1, 3]] == 0).all()


# ------------------------------------------------------------------ reward and stage logic
def test_stage_filter_monotone_hysteresis_and_smoothing():
    eye = np.eye(3)
    seq = [0, 1, 0, 1, 1, 1, 0, 2, 1, 2, 2, 2, 0]
    probs = eye[seq]
    raw, _ = StageFilter(3).run(probs)
    assert raw.tolist() == seq
    mono, _ = StageFilter(3, monotone=True, hysteresis=3).run(probs)
    # moves to 1 after three frames >= 1 (t=5), to 2 after three frames of 2 (t=11); never back
    assert mono.tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 2, 2]
    smooth, p = StageFilter(3, smoothing=3).run(probs)
    np.testing.assert_allclose(p[2], (eye[0] + eye[1] + eye[0]) / 3)
    assert smooth.tolist()[:6] == [0, 0, 0, 1, 1, 1]


def test_stage_order_filter_posterior_by_hand():
    """Two stages, advance 0.5, floor 0.1: the reset frame is stage 0 whatever it shows; each later
    frame takes one step of the chain, then weighs in ((1 - floor) p + floor / S)."""
    f = StageFilter(2, hmm_advance=0.5, hmm_floor=0.1)
    probs = np.array([[0.2, 0.8], [0.2, 0.8], [1.0, 0.0]])
    stages, post = f.run(probs)
    np.testing.assert_allclose(post[0], [1.0, 0.0])
    e = 0.9 * probs[1] + 0.05
    b1 = np.array([0.5, 0.5]) * e
    b1 /= b1.sum()
    np.testing.assert_allclose(post[1], b1)  # [0.2 * 0.9 + 0.05, 0.8 * 0.9 + 0.05] / 1: 0.23, 0.77
    np.testing.assert_allclose(post[1], [0.23, 0.77])
    prior = np.array([b1[0] * 0.5, b1[0] * 0.5 + b1[1]])  # the last stage keeps its own
    b2 = prior * (0.9 * probs[2] + 0.05)
    np.testing.assert_allclose(post[2], b2 / b2.sum())
    assert stages.tolist() == [0, 1, 0]


def test_stage_order_filter_never_jumps_or_falls_back():
    """A lone frame of a later stage does not move the estimate; stage 1 reached stays reached while
    the frames look like stage 0 again (the latched ground truth after an empty-handed drag)."""
    eye = np.eye(3) * 0.98 + 0.02 / 3
    spike = eye[[0, 0, 2, 0, 0]]
    assert StageFilter(3).run(spike)[0].tolist() == [0, 0, 2, 0, 0]
    assert StageFilter(3, hmm_advance=0.05).run(spike)[0].tolist() == [0, 0, 0, 0, 0]
    back = eye[[0, 0] + [1] * 10 + [0] * 4]
    stages, post = StageFilter(3, hmm_advance=0.05).run(back)
    assert stages.tolist() == [0, 0] + [1] * 14
    assert (post[4:, 0] < 1e-3).all() and np.allclose(post.sum(1), 1.0)
    # a batch of episodes side by side, each with its own belief
    f = StageFilter(3, hmm_advance=0.05)
    state = f.init_state(2)
    assert state["filter_belief"].shape == (2, 3) and "filter_belief" not in StageFilter(3).init_state(2)
    rows = []
    for t in range(len(back)):
        st, _, state = f.step(np.stack([back[t], spike[min(t, 4)]]), state)
        rows.append(st)
    assert np.stack(rows)[:, 0].tolist() == stages.tolist() and np.stack(rows)[:5, 1].tolist() == [0, 0, 0, 0, 0]
    with pytest.raises(KeyError, match="filter_belief"):
        f.step(back[:1], StageFilter(3).init_state(1))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"hmm_advance": 0.0}, r"hmm_advance=0.0 must be None \(no stage-order filter\) or a probability in \(0, 1\)"),
        ({"hmm_advance": 1.0}, "hmm_advance=1.0 must be None"),
        ({"hmm_advance": "0.1"}, "hmm_advance='0.1' must be None"),
        ({"hmm_advance": 0.1, "hmm_floor": 0.0}, r"hmm_floor=0.0 must be in \(0, 1\]"),
        ({"hmm_floor": 1.5}, "hmm_floor=1.5 must be in"),
    ],
)
def test_stage_order_filter_settings_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StageTerminalConfig(**kwargs)
    with pytest.raises(ValueError, match=match):
        StageFilter(3, **kwargs)


def test_stage_order_filter_scores_online_like_offline_and_survives_a_save(model, ds, tmp_path):
    ep = ds[0]
    plain = model.score_episode(_obs(ep))
    model.set_options(hmm_advance=0.1)
    try:
        offline = model.score_episode(_obs(ep))
        state = model.init_state(1)
        stages, potentials = [], []
        for t in range(ep.num_frames):
            out, state = model.score({"pixels": ep.pixels[t : t + 1], "depth": ep.depth[t : t + 1]}, state)
            stages.append(out.stage[0])
            potentials.append(out.potential[0])
        np.testing.assert_array_equal(stages, offline.stage)
        np.testing.assert_allclose(potentials, offline.potential, atol=1e-12)
        assert offline.stage[0] == 0 and (np.diff(offline.stage) >= 0).all() and (np.diff(offline.stage) <= 1).all()
        path = tmp_path / "hmm.zip"
        model.save(path)
        again = StageTerminalModel.load(path)
        assert again.config.hmm_advance == 0.1 and again.config.hmm_floor == 0.01
        np.testing.assert_allclose(again.score_episode(_obs(ep)).potential, offline.potential)
    finally:
        model.set_options(hmm_advance=None)
    np.testing.assert_allclose(model.score_episode(_obs(ep)).potential, plain.potential)
    assert StageTerminalConfig().hmm_advance is None  # off unless asked for: today's scores stay as they were


def test_potential_form_is_the_default_and_telescopes(model, ds):
    """r_0 = 0 at the reset frame, r_t = gamma * Phi_t - Phi_{t-1} with Phi = (value + progress +
    terminal) / (S + 1) in [0, 1]: the return is Phi_T - Phi_0 less (1 - gamma) per step of Phi held."""
    assert StageTerminalConfig().reward == "potential" and model.config.gamma == 0.99
    ep = ds[0]
    out = model.score_episode(_obs(ep))
    phi, ex = out.potential, out.extras
    assert ((0 <= phi) & (phi <= 1)).all() and ((0 <= ex["progress"]) & (ex["progress"] <= 1)).all()
    np.testing.assert_allclose(phi, (ex["stage_reward"] * 2 + ex["progress"] + ex["terminal_reward"]) / 4)
    assert out.reward[0] == 0.0
    np.testing.assert_allclose(out.reward[1:], 0.99 * phi[1:] - phi[:-1])
    np.testing.assert_allclose(out.reward.sum(), phi[-1] - phi[0] - 0.01 * phi[1:].sum())
    model.set_options(gamma=1.0)
    try:
        np.testing.assert_allclose(model.score_episode(_obs(ep)).reward.sum(), phi[-1] - phi[0])
    finally:
        model.set_options(gamma=0.99)
    with pytest.raises(ValueError, match="gamma"):
        StageTerminalConfig(gamma=0.0)


def test_progress_head_rises_within_stages_on_expert_frames(model, ds):
    """The within-stage progress regressor was fitted on expert frames: on them it tracks the label."""
    assert model.progress_head is not None
    ep = next(e for e in ds.episodes if e.is_expert and e.success)
    label = ep.within_stage_progress
    assert label[0] == 0.0 and label[-1] == 1.0 and label.min() >= 0 and label.max() <= 1
    pred = model.score_episode(_obs(ep)).extras["progress"]
    assert np.corrcoef(pred, label)[0, 1] > 0.8


def test_cumulative_reward_is_the_weighted_sum(model, ds):
    ep = ds[0]
    model.set_options(reward="cumulative")
    try:
        base = model.score_episode(_obs(ep))
        sr, tr = base.extras["stage_reward"], base.extras["terminal_reward"]
        assert ((0 <= sr) & (sr <= 1)).all() and set(np.unique(tr)) <= {0.0, 1.0}
        np.testing.assert_allclose(base.reward, sr + tr)
        model.set_options(w_stage=2.0, w_terminal=0.5, stage_reward="hard")
        out = model.score_episode(_obs(ep))
        np.testing.assert_allclose(out.extras["stage_reward"], out.stage / 2)
        np.testing.assert_allclose(out.reward, 2.0 * out.stage / 2 + 0.5 * out.extras["terminal_reward"])
    finally:
        model.set_options(w_stage=1.0, w_terminal=1.0, stage_reward="expected", reward="potential")
    with pytest.raises(TypeError, match="unknown stage-terminal options \\['feature'\\]"):
        model.set_options(feature="hog")


def test_perceptual_reward_scales_by_two_to_the_stage(model):
    """At its stage cluster's mean a frame's perceptual reward is exactly 2^stage / 2^(S-1)."""
    s = model.num_stages
    xs = model.perceptual_mean.copy()
    p_stage = np.eye(s)
    out = model.rewards_from_probabilities(p_stage, np.zeros(s), xs, reward="perceptual")
    np.testing.assert_allclose(out.reward, 2.0 ** np.arange(s) / 2 ** (s - 1))
    far = model.rewards_from_probabilities(p_stage, np.zeros(s), xs + 3 * model.perceptual_std, reward="perceptual")
    assert (far.reward < 0.05 * out.reward).all()


def test_monotone_stage_never_decreases_on_recorded_episodes(model, ds):
    model.set_options(monotone=True, hysteresis=2)
    try:
        for ep in ds:
            st = model.score_episode(_obs(ep)).stage
            assert (np.diff(st) >= 0).all()
    finally:
        model.set_options(monotone=False, hysteresis=3)


# ------------------------------------------------------------------ files
def test_save_load_round_trip_and_no_pickle(model, model_path, ds):
    ep = ds[1]
    again = StageTerminalModel.load(model_path)
    np.testing.assert_allclose(again.score_episode(_obs(ep)).reward, model.score_episode(_obs(ep)).reward)
    np.testing.assert_allclose(again.score_episode(_obs(ep)).extras["progress"], model.score_episode(_obs(ep)).extras["progress"])
    with zipfile.ZipFile(model_path) as z:
        assert sorted(z.namelist()) == ["arrays.safetensors", "model.json", "progress.skops", "stage.skops", "terminal.skops"]
        doc = json.loads(z.read("model.json"))
        for name in ("stage.skops", "terminal.skops", "progress.skops"):
            inner = zipfile.ZipFile(io.BytesIO(z.read(name))).namelist()  # skops: a JSON schema + .npy arrays, no pickle
            assert "schema.json" in inner and all(n == "schema.json" or n.endswith(".npy") for n in inner)
    assert doc["config"]["feature"] == "depth" and doc["meta"]["env_id"] == ENV and doc["num_stages"] == 3


def test_missing_corrupt_and_untrusted_model_files(model_path, tmp_path):
    with pytest.raises(FileNotFoundError, match="stagegym rewards fit stage-terminal"):
        StageTerminalModel.load(tmp_path / "none.zip")
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"PK\x03\x04 definitely not a zip")
    with pytest.raises(ModelFileError, match="not a zip"):
        StageTerminalModel.load(junk)
    truncated = tmp_path / "trunc.zip"
    truncated.write_bytes(model_path.read_bytes()[: 2000])
    with pytest.raises(ModelFileError):
        StageTerminalModel.load(truncated)
    # a classifier entry that would call a function outside the trust list (os.system) is refused, not loaded
    import os

    import skops.io as sio
    from sklearn.preprocessing import FunctionTransformer

    def swap_stage_entry(payload, name):
        path = tmp_path / name
        with zipfile.ZipFile(model_path) as src, zipfile.ZipFile(path, "w") as dst:
            for entry in src.namelist():
                dst.writestr(entry, sio.dumps(payload) if entry == "stage.skops" else src.read(entry))
        return path

    with pytest.raises(ModelFileError, match=r"outside the trusted list \(\['posix.system'\]\)"):
        StageTerminalModel.load(swap_stage_entry(FunctionTransformer(os.system), "evil.zip"))
    # trusted types, but not the classifier the config names
    with pytest.raises(ModelFileError, match="holds a fitted FunctionTransformer, expected a fitted RandomForestClassifier"):
        StageTerminalModel.load(swap_stage_entry(FunctionTransformer(np.log1p), "other.zip"))


# ------------------------------------------------------------------ the env wrapper
class ScrambleInfo(gym.Wrapper):
    """Replace every ground-truth info key with random values (what a blind reward must not notice)."""

    def __init__(self, env: gym.Env, seed: int) -> None:
        super().__init__(env)
        self.rng = np.random.default_rng(seed)

    def _scramble(self, info):
        n = len(info["stages_done"])
        return {
            **info,
            "stage": int(self.rng.integers(0, n + 1)),
            "stages_done": self.rng.random(n) < 0.5,
            "stage_completed": int(self.rng.integers(-1, n)),
            "is_success": bool(self.rng.random() < 0.5),
            "potential": float(self.rng.random()),
        }

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._scramble(info)

    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        return obs, r, te, tr, self._scramble(info)


def _run(env, ep, steps=None):
    obs, info = env.reset(seed=ep.seed)
    rewards, stages, infos = [], [info["reward_stage"]], []
    for action in ep.actions[:steps]:
        obs, r, te, tr, info = env.step(action)
        rewards.append(r)
        stages.append(info["reward_stage"])
        infos.append(info)
        if te or tr:
            break
    return np.array(rewards), np.array(stages), infos


def test_wrapper_matches_offline_scoring_and_keeps_env_reward(model, ds):
    """Online (wrapper, frame by frame) = offline (recorded episode, batched); env reward in info."""
    ep = ds[0]
    env = LearnedReward(gym.make(ENV, **ds.meta.env_kwargs), model)
    rewards, stages, infos = _run(env, ep)
    offline = model.score_episode(_obs(ep))
    np.testing.assert_allclose(rewards, offline.reward[1:], atol=1e-9)
    np.testing.assert_array_equal(stages, offline.stage)
    np.testing.assert_array_equal([i["env_reward"] for i in infos], ep.rewards)
    assert {"reward_terminal_prob", "reward_stage_reward", "reward_perceptual"} <= set(infos[-1])
    env.close()


def test_wrapper_is_blind_to_ground_truth_info(model, ds):
    ep = ds[0]
    plain = LearnedReward(gym.make(ENV, **ds.meta.env_kwargs), model)
    scrambled = LearnedReward(ScrambleInfo(gym.make(ENV, **ds.meta.env_kwargs), seed=1), model)
    r1, s1, _ = _run(plain, ep)
    r2, s2, infos = _run(scrambled, ep)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(s1, s2)
    # the scrambled info reached the wrapper (and was passed on untouched), so the equality is not vacuous
    assert [i["stage"] for i in infos] != ep.stage[1:].tolist()
    plain.close()
    scrambled.close()


def test_wrapper_refuses_envs_it_cannot_read(model, model_path):
    with pytest.raises(ValueError, match="reads depth; make the env with depth=True"):
        LearnedReward(gym.make(ENV), model)
    with pytest.raises(ValueError, match="depth=True"):
        LearnedReward(gym.make(ENV, obs_mode="pixels"), model)
    with pytest.raises(ValueError, match="width=64, height=64"):
        LearnedReward(gym.make(ENV, obs_mode="pixels", depth=True, width=48, height=48), model)
    with pytest.raises(ValueError, match="fitted on stagegym/PushBall-v0 demonstrations, not stagegym/Tetris-v0"):
        LearnedReward(gym.make("stagegym/Tetris-v0", obs_mode="pixels", depth=True), model)
    with pytest.raises(ValueError, match="needs model_path=PATH"):
        make_stage_terminal(gym.make(ENV, obs_mode="pixels", depth=True))
    env = make_stage_terminal(gym.make(ENV, obs_mode="pixels", depth=True), model_path=model_path, smoothing=3)
    assert isinstance(env, LearnedReward) and env.model.config.smoothing == 3
    with pytest.raises(TypeError, match="unknown stage-terminal options"):
        make_stage_terminal(gym.make(ENV, obs_mode="pixels", depth=True), model_path=model_path, colour="red")


@pytest.mark.skipif("stage-terminal" not in available_rewards(), reason="entry point not registered yet (reinstall after the pyproject change)")
def test_entry_point_resolves(model_path):
    env = make_reward("stage-terminal", gym.make(ENV, obs_mode="pixels", depth=True), model_path=model_path)
    assert isinstance(env, LearnedReward)


# ------------------------------------------------------------------ Siamese terminal
def test_siamese_terminal_separates_terminal_frames(ds):
    fr = ds.frames(keys=("pixels",))
    net = SiameseTerminal(stack=2, steps=40, batch=16, seed=0)
    net.fit(fr.obs["pixels"], fr.terminal, fr.episode)
    assert np.mean(net.losses[-10:]) < np.mean(net.losses[:10])
    from stagegym.wrappers.features import stack_indices

    p = net.predict_proba(fr.obs["pixels"][stack_indices(fr.episode, 2)])[:, 1]
    assert p[fr.terminal].mean() > p[~fr.terminal].mean() + 0.2


# ------------------------------------------------------------------ evaluation
def test_episode_folds_partition_and_balance_successes(ds):
    splits = episode_folds(ds, folds=2, repeats=5, seed=0)
    assert len(splits) == 10
    success = np.array([ep.success for ep in ds])
    for r in range(5):
        (tr_a, te_a), (tr_b, te_b) = splits[2 * r], splits[2 * r + 1]
        assert sorted(np.r_[te_a, te_b].tolist()) == list(range(len(ds)))
        np.testing.assert_array_equal(tr_a, te_b)
        assert abs(int(success[te_a].sum()) - int(success[te_b].sum())) <= 1
    assert len({tuple(s[1]) for s in splits}) > 2  # the repeats reshuffle


def test_cross_validation_counts_every_test_frame_once_per_repeat(ds):
    cfg = StageTerminalConfig(feature="depth", classifier="rf", rf_trees=20, monotone=False)
    rep = cross_validate(ds, cfg, repeats=2, traces=3)
    assert len(rep.folds) == 4
    assert rep.stage_confusion.sum() == 2 * ds.total_frames and rep.stage_confusion.shape == (3, 3)
    assert rep.terminal_confusion.sum() == 2 * ds.total_frames
    for m in rep.METRICS:
        v = rep.mean(m)
        assert np.isnan(v) or 0.0 <= v <= 1.0
    assert rep.mean("stage_acc_train") > 0.95  # a forest memorises its training folds
    # chance level: predicting the most common class of the data
    majority = np.bincount(ds.frames().stage_class(3)).max() / ds.total_frames
    assert rep.mean("stage_acc_monotone") > majority
    assert len(rep.traces) == 3 and {t["kind"] for t in rep.traces} >= {"expert"}
    assert len({t["kind"] for t in rep.traces}) >= 2  # a failure is plotted beside a success


def test_paper_table_layout(ds):
    md, reports = paper_table(ds, ("depth",), ("knn", "rf"), repeats=1, config_kwargs={"rf_trees": 10})
    lines = md.splitlines()
    assert lines[2].startswith("| Feature | Classifier | 3 stages (test) |")
    assert lines[4].startswith("| Depth | KNN |") and lines[5].startswith("|  | RF |")
    assert set(reports) == {("depth", "knn"), ("depth", "rf")}
    acc = reports[("depth", "rf")].mean("stage_acc")
    assert f"| {100 * acc:.0f} (" in lines[5]


# ------------------------------------------------------------------ CLI
def test_cli_fit_eval_table(data_path, tmp_path, ds):
    root = typer.Typer()
    root.add_typer(rewards_app, name="rewards")
    runner = CliRunner()
    out = tmp_path / "m.zip"
    res = runner.invoke(root, ["rewards", "fit", "stage-terminal", "--data", str(data_path), "--feature", "hog", "--classifier", "knn", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert StageTerminalModel.load(out).config.feature == "hog"
    # every config field is a flag, generated from StageTerminalConfig (the SVM C and forest size too)
    res = runner.invoke(root, ["rewards", "fit", "stage-terminal", "--help"])
    assert res.exit_code == 0 and "--svm-c" in res.output and "--rf-trees" in res.output and "--no-monotone" in res.output
    svm = tmp_path / "svm.zip"
    res = runner.invoke(root, ["rewards", "fit", "stage-terminal", "--data", str(data_path), "--classifier", "svm", "--svm-c", "3.5",
                               "--feature-kwargs", '{"orientations": 6}', "--train-kinds", "expert", "--monotone", "--out", str(svm)])  # fmt: skip
    assert res.exit_code == 0, res.output
    cfg = StageTerminalModel.load(svm).config
    assert (cfg.classifier, cfg.svm_c, cfg.feature_kwargs, cfg.train_kinds, cfg.monotone) == ("svm", 3.5, {"orientations": 6}, ["expert"], True)
    res = runner.invoke(root, ["rewards", "fit", "stage-terminal", "--data", str(data_path), "--feature-kwargs", "orientations=6", "--out", str(svm)])
    assert res.exit_code != 0 and "JSON object" in res.output
    res = runner.invoke(root, ["rewards", "fit", "no-such-reward", "--data", str(data_path), "--out", str(out)])
    assert res.exit_code == 2 and "unknown reward 'no-such-reward'" in res.output
    res = runner.invoke(root, ["rewards", "fit", "dense", "--data", str(data_path), "--out", str(out)])
    assert res.exit_code == 2 and "not fitted from data" in res.output and "stage-terminal" in res.output
    res = runner.invoke(root, ["rewards", "fit", "stage-terminal", "--data", str(data_path), "--feature", "sift", "--out", str(out)])
    assert res.exit_code == 2 and "unknown feature 'sift'" in res.output
    plot, js = tmp_path / "m.png", tmp_path / "m.json"
    # the paper's protocol cross-validates on the training data itself: in-sample by design, so allowed explicitly
    args = ["rewards", "eval", str(out), "--data", str(data_path), "--cv", "--repeats", "1", "--ladder-noise", "", "--plot", str(plot), "--json", str(js)]
    res = runner.invoke(root, args)
    assert res.exit_code == 2 and "not held-out data" in " ".join(res.output.replace("│", " ").split())
    res = runner.invoke(root, [*args, "--allow-overlap"])
    assert res.exit_code == 0, res.output
    assert "in-sample" in res.output and "stage accuracy (test, per frame)" in res.output and "stage confusion" in res.output
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(js.read_text())
    assert doc["cv"]["folds"] == 2 and 0 <= doc["cv"]["stage_acc"]["mean"] <= 1
    assert np.array(doc["cv"]["stage_confusion"]).sum() == ds.total_frames
    md = tmp_path / "t.md"
    res = runner.invoke(root, ["rewards", "table", "--data", str(data_path), "--features", "depth", "--classifiers", "rf", "--repeats", "1", "--out", str(md)])
    assert res.exit_code == 0, res.output
    assert "| Depth | RF |" in md.read_text()
    res = runner.invoke(root, ["rewards", "table", "--data", str(data_path), "--features", "sift"])
    assert res.exit_code == 2 and "unknown ['sift']" in res.output


def test_tcn_fold_cache_gives_the_same_cv_as_training_per_fold(ds):
    """The table shares one TCN per fold among classifiers: same numbers as training it inside each fit."""
    from stagegym.wrappers.stage_terminal import fold_trained_features

    cfg = StageTerminalConfig(feature="tcn", feature_kwargs={"steps": 8, "batch": 8}, classifier="knn")
    cached = fold_trained_features(ds, cfg, repeats=1)
    assert len(cached) == 2 and cached[0].shape == (ds.total_frames, 32)
    assert not np.allclose(cached[0], cached[1])  # each fold trains its own
    a = cross_validate(ds, cfg, repeats=1, fold_features=cached, traces=0)
    b = cross_validate(ds, cfg, repeats=1, traces=0)
    for m in ("stage_acc", "terminal_acc", "stage_acc_train"):
        assert a.mean(m) == pytest.approx(b.mean(m), abs=1e-12)


def test_siamese_terminal_model_round_trips_and_scores_online_like_offline(ds, tmp_path):
    model = StageTerminalModel(feature="depth", classifier="rf", rf_trees=10, terminal="siamese", siamese_steps=15, siamese_stack=3)
    model.fit(ds)
    assert model.siamese is not None and model.terminal_head is None
    path = tmp_path / "siamese.zip"
    model.save(path)
    with zipfile.ZipFile(path) as z:
        assert "terminal.skops" not in z.namelist()
    again = StageTerminalModel.load(path)
    ep = ds[0]
    offline = again.score_episode(_obs(ep))
    np.testing.assert_allclose(offline.extras["terminal_prob"], model.score_episode(_obs(ep)).extras["terminal_prob"], atol=1e-6)
    # one frame at a time (the wrapper's way): the 3-frame history gives the same stacks as offline
    state, online = again.init_state(1), []
    for t in range(ep.num_frames):
        out, state = again.score({"pixels": ep.pixels[t : t + 1], "depth": ep.depth[t : t + 1]}, state)
        online.append(out.extras["terminal_prob"])
    online = np.concatenate(online)
    np.testing.assert_allclose(online, offline.extras["terminal_prob"], atol=1e-6)


def test_bench_runs_the_learned_reward_with_its_model(model_path, tmp_path):
    """`stagegym bench --reward stage-terminal` with the model path given through reward_kwargs."""
    from stagegym.bench.config import make_config
    from stagegym.bench.run import run_bench
    from stagegym.bench.store import read_records

    cfg = make_config(
        env=["PushBall"],
        reward=["stage-terminal"],
        agent=["expert", "random"],
        seeds=[0],
        episodes=1,
        workers=0,
        out=tmp_path / "results.jsonl",
        report=False,
        reward_kwargs={"stage-terminal": {"model_path": str(model_path)}},
    )
    run_bench(cfg, show_progress=False)
    records = {r["run"]["agent"]: r for r in read_records(cfg.out_path)}
    assert set(records) == {"expert", "random"}
    for r in records.values():
        assert r["status"] == "ok", r.get("error")
        assert r["run"]["reward_kwargs"] == {"model_path": str(model_path)}
        # the grid names no env kwargs: the plugin declares what its model needs and the bench merges it
        assert r["run"]["env_kwargs"] == {} and r["env_kwargs"]["depth"] is True and r["env_kwargs"]["width"] == 64
    assert records["expert"]["metrics"]["success"] == 1.0 and records["random"]["metrics"]["success"] == 0.0
    # the learned reward (potential form) pays the expert, who finishes, more than random actions
    assert records["expert"]["metrics"]["mean_return"] > records["random"]["metrics"]["mean_return"]


def test_plugin_env_kwargs_come_from_the_file_alone(model, model_path):
    """What the bench merges per run is read from model.json without loading the estimators, and equals the model's."""
    from stagegym.wrappers.stage_terminal.plugin import stage_terminal_env_kwargs

    need = stage_terminal_env_kwargs(model_path)
    assert need == model.env_kwargs() == {"width": 64, "height": 64, "camera": "desk_cam", "obs_mode": "pixels+state", "depth": True}
