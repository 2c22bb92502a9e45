"""Held-out reward quality (stagegym.wrappers.quality): metric functions on hand-computed cases, the
seed-overlap refusal, batched episode scoring, the potential form's ordering, and `rewards eval`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import stagegym  # noqa: F401
from stagegym.data import collect, load, read_seed_ranges, seed_ranges
from stagegym.rewards_cli import app as rewards_app
from stagegym.wrappers.quality import (
    SeedOverlapError,
    auroc,
    check_heldout,
    epic_distance,
    evaluate,
    kendall_tau,
    policy_label,
    score_episodes,
    state_reward_epic,
    voc,
)
from stagegym.wrappers.stage_terminal import StageTerminalModel

torch.set_num_threads(1)
ENV = "stagegym/PushBall-v0"


# ------------------------------------------------------------------ metric functions
def test_voc_of_perfect_reversed_and_constant_progress():
    assert voc(np.linspace(0, 1, 20)) == pytest.approx(1.0)
    assert voc(np.linspace(1, 0, 20)) == pytest.approx(-1.0)
    assert voc(np.array([0.0, 0.0, 1.0, 1.0])) == pytest.approx(np.corrcoef([1.5, 1.5, 3.5, 3.5], [1, 2, 3, 4])[0, 1])
    assert np.isnan(voc(np.full(10, 0.3)))


def test_auroc_of_separable_identical_and_reversed_scores():
    assert auroc([3, 4, 5], [0, 1, 2]) == 1.0
    assert auroc([1, 1, 1], [1, 1]) == 0.5
    assert auroc([0, 1], [5, 6]) == 0.0
    assert auroc([2, 0], [1]) == 0.5  # one pair won, one lost
    assert np.isnan(auroc([1.0], []))


def test_kendall_tau_of_a_known_ranking():
    assert kendall_tau([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert kendall_tau([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    # one discordant pair out of six: (5 - 1) / 6
    assert kendall_tau([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(4 / 6)
    assert np.isnan(kendall_tau([1, 1, 1], [1, 2, 3]))
    with pytest.raises(ValueError, match="differ in length"):
        kendall_tau([1, 2], [1, 2, 3])


def test_epic_of_a_reward_and_its_shaped_version_is_zero():
    rng = np.random.default_rng(0)
    n = 40
    base = rng.normal(size=(n, n))  # R(i, j) for any transition i -> j
    phi = rng.normal(size=n) * 5
    gamma = 0.9
    s, s_next = rng.integers(0, n, 200), rng.integers(0, n, 200)
    pool = np.arange(n)
    r = lambda i, j: base[i, j]  # noqa: E731
    shaped = lambda i, j: 3.0 * base[i, j] + gamma * phi[j] - phi[i]  # noqa: E731
    assert epic_distance(r, shaped, s, s_next, pool, gamma=gamma) == pytest.approx(0.0, abs=1e-6)
    assert epic_distance(r, lambda i, j: -base[i, j], s, s_next, pool, gamma=gamma) == pytest.approx(1.0, abs=1e-6)
    other = rng.normal(size=(n, n))
    assert 0.5 < epic_distance(r, lambda i, j: other[i, j], s, s_next, pool, gamma=gamma) < 0.9
    # a pure shaping term is EPIC-equivalent to zero: no distance is defined
    assert np.isnan(epic_distance(r, lambda i, j: gamma * phi[j] - phi[i], s, s_next, pool, gamma=gamma))
    assert state_reward_epic(phi, 2 * phi + 1) == pytest.approx(0.0, abs=1e-7)
    assert state_reward_epic(phi, -phi) == pytest.approx(1.0)


# ------------------------------------------------------------------ data
@pytest.fixture(scope="module")
def train_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("quality") / "train.h5"
    collect(ENV, 6, 3, path, seed=0, progress=False)
    return path


@pytest.fixture(scope="module")
def heldout_path(train_path, tmp_path_factory):
    path = tmp_path_factory.mktemp("quality") / "heldout.h5"
    collect(ENV, 3, 3, path, seed=500, exclude_seeds=read_seed_ranges(train_path), progress=False)
    return path


@pytest.fixture(scope="module")
def model(train_path):
    return StageTerminalModel(feature="hog", classifier="rf", rf_trees=40).fit(load(train_path, load_state=False))


def test_seed_ranges_are_recorded_and_overlap_is_refused(train_path, heldout_path, model, tmp_path):
    assert seed_ranges([5, 3, 4, 9, 10, 0]) == [[0, 0], [3, 5], [9, 10]]
    train = load(train_path, load_state=False)
    assert read_seed_ranges(train_path) == train.seed_ranges == model.train_seeds
    lo, hi = model.train_seeds[0]
    assert lo == 0 and hi >= 8
    check_heldout(model.train_seeds, load(heldout_path, load_state=False))  # disjoint: no error
    with pytest.raises(SeedOverlapError, match="not held-out data"):
        check_heldout(model.train_seeds, train)
    with pytest.raises(ValueError, match=f"start at --seed {hi + 1}"):
        collect(ENV, 2, 0, tmp_path / "x.h5", seed=hi - 1, exclude_seeds=model.train_seeds, progress=False)
    assert not (tmp_path / "x.h5").exists()


def test_dataset_records_the_simulator_potential(heldout_path):
    ds = load(heldout_path, load_state=False)
    for ep in ds.episodes:
        assert ep.potential is not None and ep.potential.shape == (ep.num_frames,)
        assert ((0 <= ep.potential) & (ep.potential <= 1)).all()
        if ep.success:
            assert ep.potential[-1] == pytest.approx(1.0) and ep.potential[0] < 0.5


def test_batched_scoring_equals_scoring_each_episode_alone(model, heldout_path):
    eps = load(heldout_path, load_state=False).episodes
    together = score_episodes(model, eps)
    for ep, out in zip(eps, together):
        alone = score_episodes(model, [ep])[0]
        np.testing.assert_allclose(out.reward, alone.reward)
        np.testing.assert_array_equal(out.stage, alone.stage)
        np.testing.assert_allclose(out.reward, model.score_episode({"pixels": ep.pixels}).reward)


def test_potential_form_pays_every_expert_more_than_every_failure(model, heldout_path):
    """The default potential form on held-out seeds: expert returns above every mistake and random
    episode (they run to the time limit and pay (1 - gamma) Phi for every step they linger)."""
    ds = load(heldout_path, load_state=False)
    rep = evaluate(model, ds, train_seeds=model.train_seeds)
    assert rep.expert_above_all is True
    assert set(rep.auroc) == {"mistake:knock", "mistake:short", "random"} and rep.auroc_min == 1.0
    assert len(rep.returns["expert"]) == 3 and max(rep.returns["random"]) < min(rep.returns["expert"])
    assert rep.confusion.sum() == rep.frames == sum(ep.num_frames for ep in ds.episodes)
    assert rep.stage_accuracy == pytest.approx(np.trace(rep.confusion) / rep.frames)
    assert 0.5 < rep.voc <= 1.0 and 0.0 <= rep.epic < 0.8
    # each rung's final predicted potential is the mean over its episodes of the potential's last value
    outs = score_episodes(model, list(ds.episodes))
    for rung in rep.ladder:
        last = [o.potential[-1] for ep, o in zip(ds.episodes, outs) if policy_label(ep) == rung["policy"]]
        assert rung["episodes"] == len(last) and rung["learned_final_potential"] == pytest.approx(np.mean(last))
    phis = [r["learned_final_potential"] for r in rep.ladder]
    assert rep.kendall_potential == pytest.approx(kendall_tau(phis, [r["true_progress"] for r in rep.ladder]))
    assert rep.summary()["kendall_potential"] == rep.kendall_potential and "final predicted potential" in rep.markdown()
    # the paper's cumulative form on the same episodes pays the failures more (why it is not the default)
    model.set_options(reward="cumulative")
    try:
        cum = evaluate(model, ds)
    finally:
        model.set_options(reward="potential")
    assert cum.expert_above_all is False and max(cum.returns["random"]) > min(cum.returns["expert"])


# ------------------------------------------------------------------ CLI
def test_rewards_eval_refuses_training_data_and_reports_heldout(model, train_path, heldout_path, tmp_path):
    path = tmp_path / "m.zip"
    model.save(path)
    runner = CliRunner()
    res = runner.invoke(rewards_app, ["eval", str(path), "--data", str(train_path)])
    text = " ".join(res.output.replace("│", " ").split())
    assert res.exit_code == 2 and "not held-out data" in text and "--disjoint-from" in text
    out = tmp_path / "q.json"
    res = runner.invoke(rewards_app, ["eval", str(path), "--data", str(heldout_path), "--ladder-noise", "1.0", "--ladder-episodes", "2",
                                      "--json", str(out), "--markdown", str(tmp_path / "q.md"), "--plot", str(tmp_path / "q.png"),
                                      "--curves", str(tmp_path / "c.png")])  # fmt: skip
    assert res.exit_code == 0, res.output
    import imageio.v3 as iio

    grid = iio.imread(tmp_path / "c.png")
    # one column per held-out kind (expert, knock, short, random): at least 4 x 3.2 inches at 110 dpi
    assert grid.shape[1] == round(4 * 3.2 * 110) and grid.shape[0] == round(4.6 * 110)
    doc = json.loads(out.read_text())["heldout"]
    assert doc["episodes"] == 6 + 2 and doc["expert_above_all"] is True
    assert {r["policy"] for r in doc["ladder"]} == {"expert@0.05", "expert@1", "mistake:knock", "mistake:short", "random"}
    assert -1.0 <= doc["kendall"] <= 1.0
    assert (tmp_path / "q.png").stat().st_size > 5000 and "| stage acc." in (tmp_path / "q.md").read_text()


def test_proprio_reads_the_robot_state_and_fixes_what_one_frame_cannot_show(model, train_path, heldout_path, tmp_path):
    """With the arm's own state beside the image the stage estimate on held-out seeds is far better
    (an arm back at its start pose after a failed push looks like one that has not begun)."""
    pro = StageTerminalModel(feature="hog", classifier="rf", rf_trees=40, proprio=True).fit(load(train_path))
    assert pro.obs_keys == ("pixels", "state") and pro.proprio_dim == 25 and pro.env_kwargs()["obs_mode"] == "pixels+state"
    path = tmp_path / "pro.zip"
    pro.save(path)
    again = StageTerminalModel.load(path)
    held = load(heldout_path)
    ep = held.episodes[0]
    np.testing.assert_allclose(again.score_episode({"pixels": ep.pixels, "state": ep.state}).reward,
                               pro.score_episode({"pixels": ep.pixels, "state": ep.state}).reward)  # fmt: skip
    with pytest.raises(KeyError, match="obs_mode='pixels\\+state'"):
        pro.score_episode({"pixels": ep.pixels})
    with_state, without = evaluate(again, held), evaluate(model, held)
    assert with_state.stage_accuracy > without.stage_accuracy + 0.08 and with_state.expert_above_all


def test_examples_are_the_first_episode_of_each_kind_with_its_curves(model, heldout_path):
    from stagegym.wrappers.quality_plots import draw_episode_curves, figure, plot_episode_grid

    held = load(heldout_path)
    rep = evaluate(model, held)
    kinds = list(dict.fromkeys(ep.kind for ep in held))
    assert [c.kind for c in rep.examples] == kinds == ["expert", "mistake:knock", "mistake:short", "random"]
    for c in rep.examples:
        ep = next(e for e in held if e.kind == c.kind)
        assert c.seed == ep.seed and len(c.reward) == len(c.predicted) == len(c.true_stage) == ep.num_frames
        np.testing.assert_array_equal(c.true_stage, ep.stage)
        assert c.episode_return == pytest.approx(rep.returns[c.kind][0])
    fig = figure(4, 3)
    ax_r, ax_s = fig.add_subplot(211), fig.add_subplot(212)
    expert = rep.examples[0]
    draw_episode_curves(ax_r, ax_s, expert.reward, expert.predicted, expert.true_stage, held.meta.stage_names)
    labels = {line.get_label(): line for line in ax_s.get_lines()}
    assert {"true stage", "predicted stage", "all stages done"} <= set(labels)
    # the true curve is "stage being worked on": capped at the last stage once all are done
    assert labels["true stage"].get_ydata().max() == 2 and ax_r.get_lines()[0].get_label() == "learned reward"
    assert [t.get_text() for t in ax_s.get_yticklabels()] == ["0 start_pose", "1 push", "2 retract"]
    assert ax_s.get_xlabel() == "step (control steps)" and ax_r.get_ylabel() == "reward / step"
    with pytest.raises(ValueError, match="no episodes to plot"):
        plot_episode_grid([], held.meta.stage_names, "x.png", title="t")
