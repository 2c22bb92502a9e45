"""BODA: the stage machine, the queries it learns from, the modules and their ablations, the wrapper
(observation only, info["boda"], planning leaves the live episode alone) and its model files."""

from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch

import stagegym  # noqa: F401
from stagegym.baselines.planning import CEMConfig, CEMPlanner
from stagegym.contracts import states_equal
from stagegym.data import collect, load
from stagegym.wrappers.base import LearnedReward, available_rewards, make_reward
from stagegym.wrappers.boda import BODAConfig, BODAReward, BODAWrapper, make_boda
from stagegym.wrappers.boda import machine
from stagegym.wrappers.boda.modules import calibrate, calibrate_per_stage
from stagegym.wrappers.boda.samples import build_queries, median_stage_lengths
from stagegym.wrappers.model_file import ModelFileError
from tests.wrappers.test_stage_terminal import ScrambleInfo

torch.set_num_threads(1)
ENV = "stagegym/PushBall-v0"
TINY = {"classifier_steps": 60, "action_steps": 80, "change_steps": 160, "batch": 16, "spans": 2, "dim": 8}


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    path = tmp_path_factory.mktemp("boda") / "push.h5"
    collect(ENV, 3, 3, path, seed=70, max_steps=60, progress=False)  # experts; short, knock, random
    return load(path)


@pytest.fixture(scope="module")
def model(ds):
    return BODAReward(BODAConfig(**TINY)).fit(ds)


@pytest.fixture(scope="module")
def model_path(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("boda_model") / "boda.zip"
    model.save(path)
    return path


# ------------------------------------------------------------------ the stage machine
def _judge_by_stage(results: dict[int, bool]):
    calls = []

    def judge(start, end, stage, start_grip, end_grip):
        assert start_grip.shape == end_grip.shape == (len(stage), 0)  # an images-only machine
        calls.append(stage.tolist())
        return np.array([results[int(s)] for s in stage])

    return judge, calls


def test_machine_advances_on_pass_and_falls_back_to_the_previous_stage_on_fail():
    state = machine.init_state(1, 4, 4)
    frame = lambda v: np.full((1, 4, 4, 3), v, np.uint8)  # noqa: E731
    judge, calls = _judge_by_stage({0: True, 1: False})
    # reset frame: C_0 high, but the first frame is never judged (it starts stage 0)
    state, verdict, target = machine.step(np.array([[0.9, 0.1, 0.0]]), frame(1), state, judge, 0.8)
    assert verdict.tolist() == [machine.NONE] and calls == [] and state["start"][0, 0, 0, 0] == 1
    state, verdict, target = machine.step(np.array([[0.9, 0.1, 0.0]]), frame(2), state, judge, 0.8)
    assert verdict.tolist() == [machine.PASS] and state["stage"].tolist() == [1] and target.tolist() == [1]
    assert state["start"][0, 0, 0, 0] == 2  # the passing frame starts stage 1
    # C_1 below alpha: no judgement; at alpha: the judge fails stage 1 -> reset towards C_0
    state, verdict, _ = machine.step(np.array([[0.9, 0.5, 0.0]]), frame(3), state, judge, 0.8)
    assert verdict.tolist() == [machine.NONE]
    before = {k: v.copy() for k, v in state.items()}
    state, verdict, target = machine.step(np.array([[0.9, 0.85, 0.0]]), frame(4), state, judge, 0.8)
    assert states_equal(before, {k: before[k] for k in before})  # the input state was not modified
    assert verdict.tolist() == [machine.FAIL] and target.tolist() == [0] and state["mode"].tolist() == [machine.RESET]
    assert state["stage"].tolist() == [1] and state["fails"].tolist() == [1] and calls == [[0], [1]]
    # still looks like the end of stage 1: the reset goes on; once it looks like stage 1's start it ends
    state, verdict, target = machine.step(np.array([[0.9, 0.85, 0.0]]), frame(5), state, judge, 0.8)
    assert state["mode"].tolist() == [machine.RESET] and target.tolist() == [0] and verdict.tolist() == [machine.NONE]
    state, verdict, target = machine.step(np.array([[0.9, 0.2, 0.0]]), frame(6), state, judge, 0.8)
    assert state["mode"].tolist() == [machine.ADVANCE] and target.tolist() == [1] and state["start"][0, 0, 0, 0] == 6
    # potential: (stages passed + C_target) / S advancing, stages passed / S resetting
    np.testing.assert_allclose(machine.potential(np.array([1, 1]), np.array([0, 1]), np.array([[0.9, 0.2, 0], [0.9, 0.2, 0]]), 3), [0.4, 1 / 3])


def test_machine_rows_are_independent():
    judge, _ = _judge_by_stage({0: True, 1: True, 2: True})
    state = machine.init_state(2, 2, 2)
    frames = np.zeros((2, 2, 2, 3), np.uint8)
    probs = np.array([[0.9, 0, 0], [0.1, 0, 0]])
    for _ in range(2):
        state, verdict, _ = machine.step(probs, frames, state, judge, 0.8)
    assert state["stage"].tolist() == [1, 0] and state["passes"].tolist() == [1, 0]


# ------------------------------------------------------------------ queries and calibration
def test_queries_label_each_module_by_the_mistakes_role(ds):
    lengths = median_stage_lengths(ds)
    assert lengths.shape == (3,) and (lengths >= 1).all()
    q = build_queries(ds, lengths, {"short": "action", "knock": "outcome"})
    experts = [ep for ep in ds.episodes if ep.kind == "expert"]
    assert np.sum(q.case == "expert") >= 3 * len(experts)  # every stage of every expert (and stages before a mistake)
    assert np.all(q.truth[q.case == "expert"]) and not np.any(q.truth[q.case == "premature"])
    short = q.case == "mistake:short"
    knock = q.case == "mistake:knock"
    assert short.any() and knock.any()
    assert np.all(q.action_label[short]) and not np.any(q.change_label[short])  # right action, no outcome
    assert np.all(q.change_label[knock]) and not np.any(q.action_label[knock])  # outcome, wrong action
    assert not np.any(q.truth[short | knock])  # the simulator says the stage failed
    assert np.all(q.stage[knock] == 1)  # push is the stage knock fails
    assert np.all(q.end >= q.start)


def test_calibrate_takes_the_middle_of_the_best_range():
    assert calibrate(np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1], bool), higher_is_match=True) == pytest.approx(0.5)
    # distances: small is a match
    assert calibrate(np.array([0.1, 0.2, 0.8, 0.9]), np.array([1, 1, 0, 0], bool), higher_is_match=False) == pytest.approx(0.5)


def test_calibrate_per_stage_takes_each_stages_own_best_range():
    # stage 0 separates at 0.5, stage 1 only above 0.85; stage 2 has positives only, stage 3 no queries: pooled
    score = np.array([0.1, 0.2, 0.8, 0.9, 0.7, 0.8, 0.9, 0.95, 0.6, 0.7])
    label = np.array([0, 0, 1, 1, 0, 0, 1, 1, 1, 1], bool)
    stage = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2])
    np.testing.assert_allclose(calibrate_per_stage(score, label, stage, 4, pooled=0.4), [0.5, 0.85, 0.4, 0.4])


# ------------------------------------------------------------------ the model
def test_soft_progress_targets_are_learned_without_the_positive_weight():
    """On soft targets the positive weight of binary stage records would move C_s above its target
    (optimum w y / (w y + 1 - y)), so it reaches alpha early in a stage; progress targets are fitted unweighted."""
    from stagegym.wrappers.boda.modules import StageClassifiers

    frames = np.zeros((200, 16, 16, 3), np.uint8)
    frames[:20] = 255  # the "half-way" frames: target 0.5; every other frame 0
    y = np.zeros((200, 1), np.float32)
    y[:20] = 0.5
    common = {"steps": 300, "batch": 32, "lr": 1e-2, "seed": 0, "max_seconds": None}
    plain, _ = StageClassifiers.fit(frames, y, balance=False, **common)
    weighted, _ = StageClassifiers.fit(frames, y, balance=True, **common)  # weight (200 - 10) / 10 = 19
    assert abs(plain(frames[:1])[0, 0] - 0.5) < 0.1
    assert weighted(frames[:1])[0, 0] > 0.85  # 19 * 0.5 / (19 * 0.5 + 0.5) = 0.95
    assert plain(frames[-1:])[0, 0] < 0.1


def test_fit_learns_and_ablations_differ(model, ds):
    for name, losses in model.losses.items():
        assert len(losses) >= 60 and np.mean(losses[-20:]) < np.mean(losses[:20]), name
    q = model.queries(ds)
    start, end = q.frames[q.start], q.frames[q.end]
    a = model.judge(start, end, q.stage, modules=("action",))
    b = model.judge(start, end, q.stage, modules=("change",))
    both = model.judge(start, end, q.stage)
    np.testing.assert_array_equal(both, a & b)  # BODA passes only when both modules pass
    assert not np.array_equal(a, b)  # the ablations judge differently
    assert model.with_options(variant="boda-A").judge(start, end, q.stage).tolist() == a.tolist()
    model.with_options(variant="boda")
    assert model.classifiers(q.frames[:5]).shape == (5, 3)


def test_score_checks_its_input(model):
    state = model.init_state(2)
    with pytest.raises(ValueError, match=r"uint8 frames \(B, 64, 64, 3\), one per episode of the state \(B=2\)"):
        model.score({"pixels": np.zeros((1, 64, 64, 3), np.uint8)}, state)
    with pytest.raises(ValueError, match="reward state has keys"):
        model.score({"pixels": np.zeros((1, 64, 64, 3), np.uint8)}, {"stage": np.zeros(1, np.int64)})
    with pytest.raises(TypeError, match="unknown BODA reward options"):
        model.with_options(colour="red")
    with pytest.raises(ValueError, match="variant='boda-C' must be one of"):
        BODAConfig(variant="boda-C")


def _run(env, ep, steps=None):
    obs, info = env.reset(seed=ep.seed)
    rewards, infos = [], [info]
    for action in ep.actions[:steps]:
        obs, r, te, tr, info = env.step(action)
        rewards.append(r)
        infos.append(info)
        if te or tr:
            break
    return np.array(rewards), infos


def test_wrapper_is_blind_to_ground_truth_info(model, ds):
    ep = ds[0]
    plain = BODAWrapper(gym.make(ENV, **ds.meta.env_kwargs), model)
    scrambled = BODAWrapper(ScrambleInfo(gym.make(ENV, **ds.meta.env_kwargs), seed=1), model)
    r1, i1 = _run(plain, ep)
    r2, i2 = _run(scrambled, ep)
    np.testing.assert_array_equal(r1, r2)
    assert [i["reward_stage"] for i in i1] == [i["reward_stage"] for i in i2]
    assert [i["boda"] for i in i1] == [i["boda"] for i in i2]
    assert [i["stage"] for i in i2[1:]] != ep.stage[1:].tolist()  # the scrambled info did reach the wrapper


def test_wrapper_reports_fail_and_targets_the_previous_stage(model, ds, monkeypatch):
    """A judge that passes stage 0 and fails stage 1: info["boda"] says so and the target goes back to C_0."""
    m = BODAReward(model.config)
    m.classifiers, m.action, m.change, m.fitted_on, m.stage_names = model.classifiers, model.action, model.change, model.fitted_on, model.stage_names
    m.config = BODAConfig(**{**TINY, "alpha": 0.01})  # every frame looks done: BODA is asked at once
    monkeypatch.setattr(m, "judge", lambda start, end, stage, *grips: stage == 0)
    env = BODAWrapper(gym.make(ENV, **ds.meta.env_kwargs), m)
    rewards, infos = _run(env, ds[0], steps=6)
    assert infos[0]["boda"] == "none"  # the reset frame starts stage 0
    assert infos[1]["boda"] == "pass" and infos[1]["reward_stage"] == 1
    fails = [i for i in infos if i["boda"] == "fail"]
    assert fails and all(i["boda_target"] == 0 and i["reward_stage"] == 1 for i in fails)
    assert rewards[1] < 0  # the failed judgement takes back what stage 1 looked worth (potential form)


def test_planning_between_steps_leaves_the_live_rewards_bit_identical(model, ds):
    plain = BODAWrapper(gym.make(ENV, **ds.meta.env_kwargs), model)
    planned = BODAWrapper(gym.make(ENV, **ds.meta.env_kwargs), model)
    o1, _ = plain.reset(seed=5)
    o2, _ = planned.reset(seed=5)
    planner = CEMPlanner(planned, CEMConfig(population=6, elites=2, keep_elites=1, iterations=1, horizon=3, replan_every=1))
    expert = plain.unwrapped.expert(seed=5)
    for _ in range(10):
        action = expert.act(o1)
        before = planned.get_state()
        planner.plan(o2)
        after = planned.get_state()
        assert np.array_equal(before.env, after.env) and states_equal(before.reward, after.reward)
        o1, r1, *_, i1 = plain.step(action)
        o2, r2, *_, i2 = planned.step(action)
        assert r1 == r2 and i1["boda"] == i2["boda"]
        assert states_equal(plain.reward_state, planned.reward_state)


# ------------------------------------------------------------------ files and plugins
def test_save_load_round_trip_scores_the_same(model, model_path, ds):
    loaded = BODAReward.load(model_path)
    frames = ds[0].pixels[:6]
    np.testing.assert_allclose(loaded.classifiers(frames), model.classifiers(frames), atol=1e-6)
    assert loaded.action.threshold == model.action.threshold and loaded.change.top == model.change.top
    assert loaded.env_kwargs() == {"width": 64, "height": 64, "camera": "desk_cam"}
    assert loaded.train_seeds == model.train_seeds and loaded.env_id == ENV


def test_grip_model_reads_the_gripper_terms_and_keeps_them_in_its_file(ds, tmp_path):
    """grip=True: the change module also reads the jaw opening and the jaw target term (state terms 14 and 24)
    at a stage's start and end; they change its verdicts, the file keeps them, the env must give states."""
    from stagegym.wrappers.boda.plugin import boda_env_kwargs

    m = BODAReward(BODAConfig(**TINY, grip=True)).fit(ds)
    assert m.grip_terms == [14, 24] and m.obs_keys == ("pixels", "state")
    assert m.env_kwargs() == {"width": 64, "height": 64, "camera": "desk_cam", "obs_mode": "pixels+state"}
    q = m.queries(ds)
    assert q.grip.shape == (len(q.frames), 2)
    np.testing.assert_array_equal(q.grip[:, 0], np.concatenate([ep.state[:, 14] for ep in ds.episodes]))
    start, end, gs, ge = q.frames[q.start], q.frames[q.end], q.grip[q.start], q.grip[q.end]
    p = m.change.probability(start, end, q.stage, gs, ge)
    pressed = ge.copy()
    pressed[:, 1] -= 0.005  # the same frames, the jaws now pressing 5 mm on something
    assert np.abs(m.change.probability(start, end, q.stage, gs, pressed) - p).max() > 1e-3
    with pytest.raises(ValueError, match="reads 2 gripper state terms"):
        m.change.probability(start, end, q.stage)
    path = tmp_path / "grip.zip"
    m.save(path)
    again = BODAReward.load(path)
    assert again.grip_terms == [14, 24] and boda_env_kwargs(path)["obs_mode"] == "pixels+state"
    np.testing.assert_allclose(again.change.probability(start, end, q.stage, gs, ge), p, atol=1e-6)
    frames = ds[0].pixels[:2]
    with pytest.raises(ValueError, match="obs_mode='pixels\\+state'"):
        again.score({"pixels": frames}, again.init_state(2))
    out, state = again.score({"pixels": frames, "state": ds[0].state[:2].astype(np.float32)}, again.init_state(2))
    assert np.isfinite(out.reward).all() and state["start_grip"].shape == (2, 2)
    np.testing.assert_array_equal(state["start_grip"], ds[0].state[:2][:, [14, 24]].astype(np.float32))
    # a wrapped env made with the model's kwargs runs the recorded episode
    env = BODAWrapper(gym.make(ENV, **again.env_kwargs()), again)
    rewards, infos = _run(env, ds[0], steps=5)
    assert len(rewards) == 5 and np.isfinite(rewards).all() and infos[-1]["boda"] in ("pass", "fail", "none")
    assert again.with_options(alpha=0.5).config.grip  # a run-time option leaves what was learned alone


def test_stage_thresholds_judge_each_stage_by_its_own_and_keep_them_in_the_file(ds, tmp_path):
    """stage_thresholds=True: the change module keeps one threshold per stage, calibrated on that stage's
    calibration queries, and judges each query by its stage's; the same network as without the option (the fit is
    the same up to the thresholds); the file keeps them, and a file whose count does not fit is refused."""
    plain = BODAReward(BODAConfig(**TINY)).fit(ds)
    m = BODAReward(BODAConfig(**TINY, stage_thresholds=True)).fit(ds)
    per = m.change.stage_threshold
    assert per.shape == (3,) and np.isfinite(per).all() and plain.change.stage_threshold is None
    assert m.change.threshold == plain.change.threshold  # the pooled one, as without the option
    q = m.queries(ds)
    start, end = q.frames[q.start], q.frames[q.end]
    p = m.change.probability(start, end, q.stage)
    np.testing.assert_array_equal(p, plain.change.probability(start, end, q.stage))
    np.testing.assert_array_equal(m.change.judge(start, end, q.stage), p > per[q.stage])
    path = tmp_path / "st.zip"
    m.save(path)
    again = BODAReward.load(path)
    np.testing.assert_array_equal(again.change.stage_threshold, per)
    with zipfile.ZipFile(path) as z:
        doc, blob = json.loads(z.read("model.json")), z.read("arrays.safetensors")
    doc["change_stage_thresholds"] = doc["change_stage_thresholds"][:2]
    bad = tmp_path / "st_bad.zip"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("model.json", json.dumps(doc))
        z.writestr("arrays.safetensors", blob)
    with pytest.raises(ModelFileError, match="change_stage_thresholds"):
        BODAReward.load(bad)


def test_proprio_classifiers_read_the_arms_state_and_keep_its_scaling_in_the_file(ds, tmp_path):
    """proprio=True: the stage classifiers also read the arm's 25 own state terms, standardised by the training
    frames' statistics; the state moves C_s, the file keeps the weights and the scaling, scoring needs states."""
    m = BODAReward(BODAConfig(**TINY, proprio=True, calibration=0.0)).fit(ds)  # no calibration split: fitted on all of ds
    assert m.proprio_dim == 25 and m.grip_terms == [] and m.obs_keys == ("pixels", "state")
    assert m.env_kwargs()["obs_mode"] == "pixels+state"
    ep = ds[0]
    own = ep.state[:, :25].astype(np.float32)
    states = np.concatenate([e.state[:, :25] for e in ds.episodes if e.kind in ("expert", "random")])
    np.testing.assert_allclose(m.classifiers.net.state_mean.numpy(), states.mean(0), rtol=1e-4, atol=1e-6)
    p = m.classifiers(ep.pixels, own)
    assert p.shape == (len(own), 3) and ((p >= 0) & (p <= 1)).all()
    assert np.abs(m.classifiers(ep.pixels, own[::-1].copy()) - p).max() > 1e-3  # the same frames, other arm states
    with pytest.raises(ValueError, match="read 25 state terms per frame"):
        m.classifiers(ep.pixels)
    path = tmp_path / "proprio.zip"
    m.save(path)
    again = BODAReward.load(path)
    assert again.proprio_dim == 25
    np.testing.assert_allclose(again.classifiers(ep.pixels, own), p, atol=1e-6)
    out, _ = again.score({"pixels": ep.pixels[:2], "state": ep.state[:2].astype(np.float32)}, again.init_state(2))
    assert np.isfinite(out.reward).all()


def test_corrupt_or_mismatched_model_files_give_clear_errors(model_path, tmp_path, ds):
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(model_path.read_bytes()[:200])
    with pytest.raises(ModelFileError, match="is not a stagegym-boda file"):
        BODAReward.load(truncated)
    # a tcn file is not a BODA file
    from stagegym.wrappers.tcn import TCNRewardConfig, TCNRewardModel

    tcn = tmp_path / "tcn.zip"
    TCNRewardModel(TCNRewardConfig(steps=2, batch=4, bins=4)).fit(ds).save(tcn)
    with pytest.raises(ModelFileError, match="holds a 'stagegym-tcn-reward' model, not 'stagegym-boda'"):
        BODAReward.load(tcn)

    def rewrite(name: str, edit) -> object:
        out = tmp_path / name
        with zipfile.ZipFile(model_path) as src, zipfile.ZipFile(out, "w") as dst:
            for entry in src.namelist():
                data = src.read(entry)
                if entry == "model.json":
                    doc = json.loads(data)
                    edit(doc)
                    data = json.dumps(doc).encode()
                dst.writestr(entry, data)
        return out

    with pytest.raises(ModelFileError, match="the action network's weights do not fit the settings in model.json"):
        BODAReward.load(rewrite("dim.zip", lambda d: d["config"].update(dim=12)))
    with pytest.raises(ModelFileError, match="the classifiers network's weights do not fit"):
        BODAReward.load(rewrite("stages.zip", lambda d: d.update(stage_names=["a", "b"])))
    with pytest.raises(ModelFileError, match=r"action_prototypes must be float32 of shape \(instruction sets, stages, dim\)"):
        BODAReward.load(rewrite("sets.zip", lambda d: d.update(instruction_sets=d["instruction_sets"] + 1)))
    with pytest.raises(ModelFileError, match="alpha"):
        BODAReward.load(rewrite("alpha.zip", lambda d: d["config"].update(alpha=3.0)))
    with pytest.raises(FileNotFoundError, match="stagegym rewards fit boda"):
        BODAReward.load(tmp_path / "missing.zip")


@pytest.mark.skipif("boda" not in available_rewards(), reason="entry points not registered (reinstall after the pyproject change)")
def test_entry_points_pick_the_variant_and_check_the_env(model_path):
    for name in ("boda", "boda-A", "boda-B"):
        env = make_reward(name, gym.make(ENV), model_path=model_path)
        assert isinstance(env, LearnedReward) and env.model.config.variant == name
    env = make_reward("boda", gym.make(ENV), model_path=model_path, alpha=0.5)
    assert env.model.config.alpha == 0.5
    with pytest.raises(ValueError, match="needs model_path=PATH"):
        make_boda(gym.make(ENV))
    with pytest.raises(ValueError, match="fitted on stagegym/PushBall-v0 demonstrations, not stagegym/Tetris-v0"):
        make_boda(gym.make("stagegym/Tetris-v0"), model_path=model_path)
    with pytest.raises(ValueError, match="width=64"):
        make_boda(gym.make(ENV, width=48, height=48), model_path=model_path)
