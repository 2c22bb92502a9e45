"""Teleop-replay: DCAE + TDNN online generation, eq. 1 blending, the stateless reward state, safe model files."""

from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch

from stagegym.contracts import Budget, copy_state, states_equal, tile_state
from stagegym.data import record_rollouts
from stagegym.wrappers.base import load_reward_plugin, reward_observation
from stagegym.wrappers.model_file import ModelFileError
from stagegym.wrappers.teleop import TeleopConfig, TeleopModel, TeleopPolicy, TeleopReplay, blend, command_action
from stagegym.wrappers.teleop import train
from stagegym.wrappers.teleop.agent import TeleopReplayAgent
from tests.wrappers.test_stage_terminal import ScrambleInfo

ENV = "stagegym/ClothFold-v0"
TINY = dict(size=32, channels=(4, 8), hidden=16, features=4, window=3, tdnn_middle=8, dcae_steps=200, tdnn_steps=200, dcae_batch=16, tdnn_batch=32, lr=3e-3)


def make_env(**kw):
    return gym.make(ENV, obs_mode="pixels+state", **kw)


@pytest.fixture(scope="module")
def ds():
    return record_rollouts(make_env, 2, seed=7000)


@pytest.fixture(scope="module")
def model(ds):
    return TeleopModel(TeleopConfig(**TINY)).fit(ds)


@pytest.fixture(scope="module")
def saved(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("teleop") / "teleop.zip"
    model.save(path)
    return path


def _obs(ep, idx):
    return {"pixels": ep.pixels[idx], "state": ep.state[idx]}


# ------------------------------------------------------------------ the model
def test_score_shapes_and_state_batch(model, ds):
    ep, c = ds[0], model.config
    state = model.init_state(3)
    assert state["window"].shape == (3, c.window, c.features + 14) and not state["started"].any()
    out, new = model.score(_obs(ep, [0, 1, 2]), state)
    assert out.reward.shape == (3,) and out.potential.shape == (3,)
    assert out.extras["command"].shape == (3, 14) and np.isfinite(out.extras["command"]).all()
    assert new["window"].shape == state["window"].shape and new["started"].all()
    assert not state["started"].any() and np.isnan(state["predicted"]).all()  # the input state is untouched
    np.testing.assert_array_equal(out.reward, 0.0)  # a fresh episode has nothing to imitate yet, nor a potential to change
    assert ((0 <= out.potential) & (out.potential <= 1)).all()


def test_window_slides_and_the_last_motion_is_copied(model, ds):
    ep = ds[0]
    seen = []

    class Recorder(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, x):
            seen.append(x.clone().numpy())
            return self.net(x)

    m = TeleopModel(model.config)
    m.__dict__.update({k: v for k, v in model.__dict__.items() if k != "tdnn"})
    m.tdnn = Recorder(model.tdnn)
    _, s1 = m.score(_obs(ep, [0]), m.init_state(1))
    row0 = m.rows(_obs(ep, [0]))[0]
    np.testing.assert_allclose(s1["window"][0], np.tile(row0, (m.config.window, 1)), atol=1e-6)  # reset: the first row repeated
    _, s2 = m.score(_obs(ep, [5]), s1)
    row5 = m.rows(_obs(ep, [5]))[0]
    np.testing.assert_array_equal(s2["window"][0, :-1], s1["window"][0, 1:])  # slid by one
    np.testing.assert_allclose(s2["window"][0, -1], row5, atol=1e-6)  # the newest row is the observation's
    inp = seen[-1][0]
    np.testing.assert_array_equal(inp[:-1], s2["window"][0, 1:])  # the TDNN's input: the window slid once more ...
    np.testing.assert_array_equal(inp[-1], s2["window"][0, -1])  # ... its new row a copy of the last executed motion
    # the command is the TDNN's newest output row, in physical units
    with torch.no_grad():
        expected = model.tdnn(torch.as_tensor(inp[None])).numpy()[0, -1]
    np.testing.assert_allclose(s2["predicted"][0], expected, atol=1e-6)
    np.testing.assert_allclose(m.motors(s2["predicted"])[0], expected[-14:] * m.std[-14:] + m.mean[-14:], rtol=1e-5)


def test_speedup_predicts_twice_per_step(model, ds):
    c = TeleopConfig(**{**TINY, "stride": 2, "predictions": 2})
    m = TeleopModel(c)
    m.__dict__.update({k: v for k, v in model.__dict__.items() if k != "config"})
    window = m.slide(np.zeros((1, c.window, c.row), np.float32), m.rows(_obs(ds[0], [0])), np.zeros(1, bool))
    first = m.predict(window)
    nxt, after = m.generate(window)
    np.testing.assert_allclose(after[0, -1], first[0])  # the first prediction was slid in ...
    np.testing.assert_allclose(nxt, m.predict(after))  # ... and the second one is executed
    spans = [slice(0, 9)]
    wins = train.windows(np.arange(9, dtype=np.float32)[:, None].repeat(c.row, 1), spans, c)
    assert wins.shape == (5 + 4, c.window, c.row)  # offsets 0 and 1 of the subsampled sequence
    np.testing.assert_array_equal(wins[c.window - 1, :, 0], [0, 2, 4][: c.window])  # rows two steps apart


def test_trained_networks_beat_untrained_ones(model, ds):
    seq = train.sequences(ds, model.config)
    fresh = TeleopModel(model.config)
    images = train.to_tensor(seq.frames)
    with torch.no_grad():
        trained_err = float(((model.dcae(images) - images) ** 2).mean())
        fresh_err = float(((fresh.dcae(images) - images) ** 2).mean())
    assert trained_err < 0.7 * fresh_err
    # the TDNN predicts the demonstrated next motion better than an untrained one
    rows = model.reference
    wins = torch.as_tensor(train.windows(rows, seq.spans(), model.config))
    with torch.no_grad():
        errs = [float(((net(train.copied_forward(wins))[:, -1] - wins[:, -1]) ** 2).mean()) for net in (model.tdnn, fresh.tdnn)]
    assert errs[0] < 0.5 * errs[1]


def test_colour_jitter_keeps_range_and_changes_colours():
    gen = torch.Generator().manual_seed(0)
    images = torch.rand(16, 3, 8, 8)
    out = train.jitter(images, 1.0, gen)
    assert out.shape == images.shape and out.min() >= 0 and out.max() <= 1
    assert not torch.allclose(out, images)
    assert torch.equal(train.jitter(images, 0.0, gen), images)


def test_cosine_schedule_ends_at_a_zero_rate_and_a_bad_name_is_refused():
    torch.manual_seed(0)
    rates = {}
    for schedule in ("constant", "cosine"):
        net = torch.nn.Linear(2, 1)
        target = torch.zeros(8, 1)
        seen = []

        def loss_of(net=net, seen=seen):
            seen.append(float(net.weight.detach().abs().sum()))
            return ((net(torch.ones(8, 2)) - target) ** 2).mean()

        train.optimise(net, TeleopConfig(lr=0.1, lr_schedule=schedule), 0.9, 50, loss_of)
        rates[schedule] = abs(seen[-1] - seen[-2])  # the weights' last move, which the rate scales
    assert rates["cosine"] < 0.05 * rates["constant"]
    with pytest.raises(ValueError, match="lr_schedule must be 'constant' or 'cosine'; got 'step'"):
        TeleopConfig(lr_schedule="step").validate()


def test_an_ensemble_averages_its_members_and_survives_a_save(ds, tmp_path):
    from stagegym.wrappers.teleop.nets import TDNNEnsemble

    two = TeleopModel(TeleopConfig(**TINY, ensemble=2)).fit(ds)
    assert isinstance(two.tdnn, TDNNEnsemble) and len(two.tdnn.members) == 2
    wins = torch.randn(5, TINY["window"], TINY["features"] + 14)
    with torch.no_grad():
        a, b = (m(wins) for m in two.tdnn.members)
        assert not torch.allclose(a, b)  # members start and sample apart
        assert torch.allclose(two.tdnn(wins), (a + b) / 2)
    path = tmp_path / "two.zip"
    two.save(path)
    back = TeleopModel.load(path)
    window = np.random.default_rng(0).normal(size=(3, TINY["window"], TINY["features"] + 14)).astype(np.float32)
    assert np.array_equal(back.predict(window), two.predict(window))
    # one member keeps the plain network's weight names: a single-network file reads as before
    assert TeleopConfig(**TINY).ensemble == 1
    single = TeleopModel(TeleopConfig(**TINY)).tdnn
    assert type(single) is train.TDNN and all(k.startswith("net.") for k in single.state_dict())
    assert all(k.startswith("members.") for k in two.tdnn.state_dict())
    with pytest.raises(ValueError, match=r"ensemble must be in \[1, 16\]; got 0"):
        TeleopConfig(ensemble=0).validate()


def test_a_chunk_horizon_feeds_copies_and_executes_the_first_future_row(model, ds):
    c = TeleopConfig(**{**TINY, "window": 5, "horizon": 3})
    # training windows: the last horizon - 1 steps padded with the last row, the future replaced by copies
    rows = np.arange(6, dtype=np.float32)[:, None].repeat(c.row, 1)
    wins = train.windows(rows, [slice(0, 6)], c)
    assert wins.shape == (6, 5, c.row)  # one window per step, as with horizon 1
    np.testing.assert_array_equal(wins[1, :, 0], [0, 0, 1, 2, 3])  # row 0 observed, rows 1-3 its future
    np.testing.assert_array_equal(wins[3, :, 0], [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(wins[-1, :, 0], [3, 4, 5, 5, 5])
    assert train.windows(rows, [slice(0, 6)], TeleopConfig(**{**TINY, "window": 5})).shape == (6, 5, c.row)
    inp = train.copied_forward(torch.as_tensor(wins[3:4]), 3).numpy()
    np.testing.assert_array_equal(inp[0, :, 0], [1, 2, 2, 2, 2])  # the three future rows hold the newest observed one
    np.testing.assert_array_equal(train.copied_forward(torch.as_tensor(wins[3:4])).numpy()[0, :, 0], [1, 2, 3, 4, 4])  # horizon 1: as before
    # online: the newest observed row copied into the last three rows, the first of them executed
    m = TeleopModel(c)
    m.fitted_on = model.fitted_on
    seen = []
    net = m.tdnn

    def record(x):
        seen.append(x.clone().numpy())
        return net(x)

    m.tdnn = record
    window = np.random.default_rng(1).normal(size=(2, 5, c.row)).astype(np.float32)
    nxt = m.predict(window)
    np.testing.assert_array_equal(seen[0][:, :2], window[:, 3:])
    np.testing.assert_array_equal(seen[0][:, 2:], np.repeat(window[:, -1:], 3, axis=1))
    with torch.no_grad():
        np.testing.assert_array_equal(nxt, net(torch.as_tensor(seen[0])).numpy()[:, -3])
    with pytest.raises(ValueError, match=r"horizon must be below window \(5\)"):
        TeleopConfig(**{**TINY, "window": 5, "horizon": 5}).validate()
    assert TeleopConfig().horizon == 1


def test_dcae_from_keeps_the_dcae_and_refits_the_tdnn(model, ds):
    c = TeleopConfig(**{**TINY, "horizon": 2, "tdnn_steps": 20})
    m = TeleopModel(c).fit(ds, dcae_from=model)
    assert m.dcae is model.dcae and m.losses["dcae"] == model.losses["dcae"]
    np.testing.assert_array_equal(m.mean, model.mean)  # the same features, the same standardisation
    assert len(m.losses["tdnn"]) == 20 and m.fitted
    with pytest.raises(ValueError, match=r"other settings \(\['features'\]\)"):
        TeleopModel(TeleopConfig(**{**TINY, "features": 5})).fit(ds, dcae_from=model)


# ------------------------------------------------------------------ blending and the wrapper
def test_blend_is_equation_one():
    out, pred = np.array([1.0, -1.0, 0.5]), np.array([-0.5, 0.5, 0.5])
    np.testing.assert_allclose(blend(out, pred, 0.3), 0.3 * out + 0.7 * pred, rtol=1e-6)
    np.testing.assert_allclose(blend(out, pred, 0.0), pred)
    np.testing.assert_allclose(blend(out, pred, 1.0), out)


def test_wrapper_executes_the_blend(model, ds):
    env = TeleopReplay(make_env(), model, P=0.25)
    obs, _ = env.reset(seed=ds[0].seed)
    outside = np.full(14, 0.4, np.float32)
    expected_pred = env.predicted_action()
    _, r, _, _, info = env.step(outside)
    np.testing.assert_allclose(info["predicted_action"], expected_pred)
    np.testing.assert_allclose(info["executed_action"], np.clip(0.25 * outside + 0.75 * expected_pred, -1, 1), atol=1e-6)
    assert np.isfinite(r) and "reward_imitation" in info and "reward_progress" in info and "env_reward" in info
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="P is the outside signal"):
        TeleopReplay(make_env(), model, P=1.5)
    env.close()


def test_command_action_reaches_the_commanded_joints(model):
    env = make_env()
    env.reset(seed=3)
    base = env.unwrapped
    cmd = np.concatenate([base.arm_targets() + 0.05, [0.0, 0.045]])
    action = command_action(env, cmd)
    np.testing.assert_allclose(action[:12], 0.05 / 0.12, rtol=1e-5)
    np.testing.assert_allclose(action[12:], [1.0, -1.0], atol=1e-6)  # closed, open
    half = np.concatenate([base.arm_targets(), [0.019, 0.026]])  # partly closed, partly open
    np.testing.assert_allclose(command_action(env, half)[12:], [1 - 2 * 0.019 / 0.045, 1 - 2 * 0.026 / 0.045], rtol=1e-5)
    np.testing.assert_array_equal(command_action(env, half, binary_grip=True)[12:], [1.0, -1.0])  # below half open: closed
    env.close()


def test_binary_grip_reaches_the_policy_and_survives_a_save(model, ds, tmp_path):
    import dataclasses

    assert TeleopConfig().binary_grip is False
    m = TeleopModel(dataclasses.replace(model.config, binary_grip=True))
    m.__dict__.update({k: v for k, v in model.__dict__.items() if k != "config"})
    env = make_env()
    obs, _ = env.reset(seed=3)
    plain, binary = TeleopPolicy(env, model), TeleopPolicy(env, m)
    a, b = plain(obs), binary(obs)
    np.testing.assert_array_equal(a[:12], b[:12])  # the same networks, the same arm command
    assert set(np.unique(b[12:])) <= {-1.0, 1.0}
    m.save(tmp_path / "b.zip")
    assert TeleopModel.load(tmp_path / "b.zip").config.binary_grip is True
    env.close()


def test_planner_copies_leave_the_live_episode_unchanged(model, ds):
    env = TeleopReplay(make_env(), model, P=0.5)
    obs, _ = env.reset(seed=ds[0].seed)
    obs, *_ = env.step(np.zeros(14, np.float32))
    snap = env.get_state()
    live = copy_state(env.reward_state)
    batch = {k: np.repeat(v, 4, axis=0) for k, v in reward_observation(model, obs, env).items()}
    model.score(batch, tile_state(env.reward_state, 4))  # a planner scoring 4 candidates
    assert states_equal(env.reward_state, live)
    a = np.full(14, 0.2, np.float32)
    first = env.step(a)
    env.set_state(snap)
    again = env.step(a)
    assert first[1] == again[1]
    np.testing.assert_array_equal(first[4]["executed_action"], again[4]["executed_action"])
    np.testing.assert_array_equal(first[0]["state"], again[0]["state"])
    env.close()


def test_wrapper_is_blind_to_ground_truth_info(model, ds):
    ep = ds[0]
    runs = []
    for env in (TeleopReplay(make_env(), model, P=0.5), TeleopReplay(ScrambleInfo(make_env(), seed=1), model, P=0.5)):
        env.reset(seed=ep.seed)
        runs.append([env.step(a)[1:] for a in ep.actions[:8]])
        env.close()
    np.testing.assert_array_equal([s[0] for s in runs[0]], [s[0] for s in runs[1]])
    assert [s[3]["stage"] for s in runs[1]] != ep.stage[1:9].tolist()  # the scrambled info reached the wrapper


# ------------------------------------------------------------------ files, plugin, agent
def test_save_load_round_trip_and_plugin(model, saved, ds):
    loaded = TeleopModel.load(saved)
    obs = _obs(ds[0], [0, 3])
    a, sa = model.score(obs, model.init_state(2))
    b, sb = loaded.score(obs, loaded.init_state(2))
    np.testing.assert_allclose(a.extras["command"], b.extras["command"], atol=1e-6)
    assert states_equal(sa, sb) or np.allclose(sa["window"], sb["window"], atol=1e-6)
    assert loaded.train_seeds == ds.seed_ranges
    plugin = load_reward_plugin("teleop-replay")
    assert plugin.required_env_kwargs(model_path=str(saved)) == {"width": 64, "height": 64, "camera": "head"}
    env = plugin.wrap(make_env(), model_path=str(saved))
    assert isinstance(env, TeleopReplay) and env.P == 1.0
    env.close()


def test_corrupt_or_mismatched_files_give_clear_errors(saved, tmp_path):
    with pytest.raises(FileNotFoundError, match="rewards fit teleop-replay"):
        TeleopModel.load(tmp_path / "missing.zip")
    data = saved.read_bytes()
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="not a stagegym-teleop-replay file"):
        TeleopModel.load(truncated)
    with zipfile.ZipFile(saved) as z:
        doc, blob = json.loads(z.read("model.json")), z.read("arrays.safetensors")

    def rewrite(name, doc=doc, blob=blob):
        path = tmp_path / name
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("model.json", json.dumps(doc))
            z.writestr("arrays.safetensors", blob)
        return path

    with pytest.raises(ModelFileError, match="window"):
        TeleopModel.load(rewrite("bad_window.zip", doc={**doc, "config": {**doc["config"], "window": 0}}))
    with pytest.raises(ModelFileError, match="do not fit the settings"):
        TeleopModel.load(rewrite("other_shape.zip", doc={**doc, "config": {**doc["config"], "hidden": 17}}))
    with pytest.raises(ModelFileError, match="reference.rows"):
        TeleopModel.load(rewrite("rows.zip", doc={**doc, "reference_rows": doc["reference_rows"] + 1}))
    with pytest.raises(ModelFileError, match="arrays.safetensors is damaged"):
        TeleopModel.load(rewrite("blob.zip", blob=blob[:100]))
    with pytest.raises(ModelFileError, match="not 'stagegym-teleop-replay'"):
        TeleopModel.load(rewrite("foreign.zip", doc={**doc, "format": "stagegym-tcn-reward"}))


def test_agent_learns_and_acts(ds, saved):
    agent = TeleopReplayAgent(model_path=str(saved))
    agent.learn(make_env, budget=Budget(), seed=0)
    env = make_env()
    obs, _ = env.reset(seed=11)
    policy = agent.policy(env)
    policy.reset()
    assert isinstance(policy, TeleopPolicy)
    for _ in range(3):
        action = policy(obs)
        assert action.shape == (14,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1)
        obs, *_ = env.step(action)
    env.close()
    with pytest.raises(TypeError, match="unknown arguments"):
        TeleopReplayAgent(windows=3)
    # demonstrations on the trained cloths, evaluation on the run's (the untrained ones)
    twin = TeleopReplayAgent(demo_cloth="trained")._demo_factory(lambda: make_env(cloth="untrained"))()
    assert twin.unwrapped.cloth_types == ("A", "B", "C")
    twin.close()


def test_window_weights_draw_only_weighted_windows_and_bad_ones_are_refused(model, ds):
    c = TeleopConfig(**{**TINY, "tdnn_steps": 150})
    rng = np.random.default_rng(0)
    wins = rng.normal(size=(40, c.window, c.row)).astype(np.float32)
    weights = np.zeros(40)
    weights[:4] = 1.0  # four windows only: the TDNN learns those and never sees the rest as targets
    net, losses = train.train_tdnn(c, [wins], weights)
    with torch.no_grad():
        t = torch.as_tensor(wins)
        err = ((net(train.copied_forward(t)) - t) ** 2).mean(dim=(1, 2)).numpy()
    assert err[:4].mean() < 0.5 * err[4:].mean() and len(losses) == 150
    for bad in (np.zeros(40), np.ones(39), -np.ones(40)):
        with pytest.raises(ValueError, match="window weights must be 40 finite values >= 0"):
            train.train_tdnn(c, [wins], bad)
    with pytest.raises(ValueError, match=r"row_weights must hold one weight per expert frame"):
        TeleopModel(TeleopConfig(**{**TINY, "tdnn_steps": 5})).fit(ds, dcae_from=model, row_weights=np.ones(3))


def test_takeover_row_weights_mask_the_rows_after_the_models_actions():
    from stagegym.wrappers.teleop.takeover import row_weights

    # row r is the observation after action r - 1: span (0, 2) masks rows 1 and 2, the frame before keeps its weight
    assert row_weights([4, 3], [(0, 2), None]).tolist() == [1, 0, 0, 1, 1, 1, 1]
    assert row_weights([3], [(0, 0)]).tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="one span per episode; got 1 spans for 2 episodes"):
        row_weights([3, 3], [None])


def test_takeover_operator_drives_with_the_model_then_hands_over(model, tmp_path):
    from stagegym.data import load
    from stagegym.data.collect import collect
    from stagegym.envs.nextage.cloth_fold import FoldOperator
    from stagegym.envs.nextage.teleop import AUTO
    from stagegym.wrappers.teleop.takeover import MODEL_LEVEL, TakeoverOperator, takeover_driver

    env = make_env()
    obs, _ = env.reset(seed=7100)
    base = env.unwrapped
    op, ref = TakeoverOperator(base, model, 3, noise=0.0, seed=5), TeleopPolicy(base, model)
    for _ in range(3):  # the model's own steps: exactly what the model alone would command
        want = ref(obs)
        np.testing.assert_array_equal(op.act(obs), want)
        assert op.level == MODEL_LEVEL and op.operator is None and op.mistake_span == (0, op.steps)
        obs, *_ = env.step(want)
    # the takeover: an operator made from this state (the same seed) gives the same first action
    twin = base.copy()
    twin.set_state(base.get_state())
    first = FoldOperator(twin, noise=0.0, seed=5).resume().act(obs)
    np.testing.assert_array_equal(op.act(obs), first)
    assert op.took_over and not op.folded_at_switch and op.mistake_span == (0, 3) and op.level == AUTO
    # a cloth already folded at the switch: the operator only releases and goes home (its END level)
    late = TakeoverOperator(base, model, 0)
    base.folded = lambda: True
    late.act(obs)
    assert late.folded_at_switch and late.operator.phase == "end"
    del base.folded
    env.close()
    with pytest.raises(ValueError, match="switch must be"):
        takeover_driver(model, (5, 2))
    # through collect: the model's steps are recorded at their own command level, the operator's at its own
    made = []
    path = tmp_path / "takeover.h5"
    collect(ENV, 1, 0, path, seed=7200, successful_only=False, max_steps=6, progress=False, driver=takeover_driver(model, (2, 2), made=made))
    ep = load(path).episodes[0]
    assert len(made) == 1 and made[0].switch == 2 and made[0].mistake_span == (0, 2)
    assert ep.commands.tolist()[:3] == [MODEL_LEVEL, MODEL_LEVEL, AUTO]
    # in memory (the agent's way): the same driver, and each kept episode reported with its position
    made, seen = [], []
    ds = record_rollouts(make_env, 2, seed=7200, successful_only=False, max_steps=4, driver=takeover_driver(model, (1, 3), made=made),
                         on_episode=lambda pos, e: seen.append((pos, made[-1].switch, e.commands.tolist())))  # fmt: skip
    assert len(ds) == 2 and [p for p, *_ in seen] == [0, 1]
    for _, switch, commands in seen:
        assert commands[:switch] == [MODEL_LEVEL] * switch and commands[switch] == AUTO


def test_merge_takeovers_renumbers_and_masks_only_the_takeovers(ds):
    import dataclasses

    from stagegym.data import Dataset
    from stagegym.wrappers.teleop.takeover import merge_takeovers

    takeover = ds.select([1])
    merged, weights = merge_takeovers(ds, [(takeover, [(0, 2)])])
    n0, n1 = ds.episodes[0].num_frames, ds.episodes[1].num_frames
    assert [ep.id for ep in merged.episodes] == [0, 1, 2] and len(weights) == n0 + 2 * n1
    assert weights[: n0 + n1].all() and weights[n0 + n1 : n0 + n1 + 3].tolist() == [1, 0, 0] and weights[n0 + n1 + 3 :].all()
    failed = Dataset.from_episodes(ds.meta, [dataclasses.replace(ds.episodes[0], success=False)])
    with pytest.raises(ValueError, match="successful episodes only"):
        merge_takeovers(ds, [(failed, [(0, 1)])])
