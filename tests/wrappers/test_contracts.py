"""The reward contract end to end: every learned plugin keeps the live episode's rewards bit-identical
whether or not a planner scores candidates in between; plugins (a third party's too) resolve by entry
point and run in `stagegym bench`; nothing outside stagegym/envs reaches into an env's private state."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import stagegym  # noqa: F401
from stagegym.baselines.planning import CEMConfig, CEMPlanner
from stagegym.contracts import states_equal
from stagegym.data import collect, load
from stagegym.wrappers import LearnedReward, make_reward

torch.set_num_threads(1)
ENV = "stagegym/PushBall-v0"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    path = tmp_path_factory.mktemp("contracts") / "push.h5"
    collect(ENV, 3, 2, path, seed=60, max_steps=50, progress=False)
    return load(path)


def _models(ds):
    """One fitted model per learned plugin, with every episodic option switched on."""
    from stagegym.templates.reward import GoalImageReward
    from stagegym.wrappers.boda import BODAConfig, BODAReward
    from stagegym.wrappers.stage_terminal import StageTerminalModel
    from stagegym.wrappers.tcn import TCNRewardConfig, TCNRewardModel

    return {
        "stage-terminal": StageTerminalModel(
            feature="depth", classifier="rf", rf_trees=10, terminal="siamese", siamese_stack=2, siamese_steps=5,
            smoothing=3, monotone=True, hysteresis=2,
        ).fit(ds),  # fmt: skip
        "tcn": TCNRewardModel(TCNRewardConfig(steps=5, batch=8, bins=10)).fit(ds),
        "goal-image": GoalImageReward().fit(ds),
        # alpha low so that BODA judges (and its stage machine moves) within the test's few steps
        "boda": BODAReward(BODAConfig(alpha=0.3, classifier_steps=20, action_steps=10, change_steps=10, batch=8, spans=1, dim=8)).fit(ds),
    }


@pytest.fixture(scope="module")
def models(ds):
    return _models(ds)


@pytest.mark.parametrize("plugin", ["stage-terminal", "tcn", "goal-image", "boda"])
def test_planning_between_steps_leaves_the_live_rewards_bit_identical(models, ds, plugin):
    model = models[plugin]
    kwargs = {**ds.meta.env_kwargs}
    plain = LearnedReward(gym.make(ENV, **kwargs), model)
    planned = LearnedReward(gym.make(ENV, **kwargs), model)
    o1, i1 = plain.reset(seed=5)
    o2, i2 = planned.reset(seed=5)
    planner = CEMPlanner(planned, CEMConfig(population=6, elites=2, keep_elites=1, iterations=1, horizon=3, replan_every=1))
    assert planner._reward_kind == "model"  # noqa: SLF001 - the planner plans on the learned reward itself
    expert = plain.unwrapped.expert(seed=5)
    for t in range(12):
        action = expert.act(o1)
        before = planned.get_state()
        result = planner.plan(o2)  # K candidates scored from copies of the live reward state
        assert np.isfinite(result.best_score)
        after = planned.get_state()
        assert np.array_equal(before.env, after.env) and states_equal(before.reward, after.reward)
        o1, r1, *_, i1 = plain.step(action)
        o2, r2, *_, i2 = planned.step(action)
        assert r1 == r2, f"{plugin}: step {t} reward {r1} != {r2} after planning"
        assert states_equal(plain.reward_state, planned.reward_state)
        assert {k: np.asarray(v).tolist() for k, v in i1.items()} == {k: np.asarray(v).tolist() for k, v in i2.items()}


@pytest.mark.parametrize("plugin", ["stage-terminal", "tcn", "goal-image", "boda"])
def test_score_is_pure_and_batched_rows_are_independent(models, ds, plugin):
    """Scoring must not change its input state, and row i of a batch equals scoring row i alone."""
    model = models[plugin]
    ep = ds[0]
    obs = {k: getattr(ep, k)[:4] for k in model.obs_keys}
    state = model.init_state(1)
    for t in range(2):  # give the episode some history first
        _, state = model.score({k: v[t : t + 1] for k, v in obs.items()}, state)
    tiled = {k: np.repeat(v, 2, axis=0) for k, v in state.items()}
    fresh = model.init_state(1)
    mixed = {k: np.concatenate([tiled[k][:1], fresh[k]]) for k in state}
    kept = {k: v.copy() for k, v in mixed.items()}
    batch = {k: v[2:4] for k, v in obs.items()}
    out, new = model.score(batch, mixed)
    assert states_equal(mixed, kept)
    alone0, _ = model.score({k: v[:1] for k, v in batch.items()}, state)
    alone1, _ = model.score({k: v[1:] for k, v in batch.items()}, model.init_state(1))
    # float32 convolutions may round differently in a batch of 2 than alone (torch), hence not exact
    np.testing.assert_allclose(out.reward, np.r_[alone0.reward, alone1.reward], rtol=0, atol=1e-5)
    assert set(new) == set(state)


def test_a_reward_wrapper_the_planner_cannot_evaluate_raises():
    env = gym.wrappers.TransformReward(gym.make(ENV, reward_type="dense"), lambda r: 2 * r)
    with pytest.raises(ValueError, match="TransformReward changes the reward"):
        CEMPlanner(env, CEMConfig(population=4, elites=2, keep_elites=1, iterations=1, horizon=2, replan_every=1))


def _third_party_dist(tmp_path: Path) -> Path:
    """A package metadata folder on sys.path declaring the template plugin as another project would."""
    site = tmp_path / "site"
    info = site / "goal_image_plugin-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: goal-image-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text('[stagegym.rewards]\ngoal-image = stagegym.templates.reward:plugin\n')
    return site


def test_template_reward_plugin_is_found_by_entry_point_and_runs_in_bench(ds, tmp_path, monkeypatch):
    from stagegym.bench.config import make_config
    from stagegym.bench.run import run_bench
    from stagegym.bench.store import read_records
    from stagegym.templates.reward import GoalImageReward
    from stagegym.wrappers.boda import BODAConfig, BODAReward
    from stagegym.wrappers import available_rewards

    assert "goal-image" not in available_rewards()
    monkeypatch.syspath_prepend(str(_third_party_dist(tmp_path)))
    assert "goal-image" in available_rewards()
    model_path = tmp_path / "goal.safetensors"
    GoalImageReward().fit(ds).save(model_path)
    env = make_reward("goal-image", gym.make(ENV, obs_mode="pixels"), model_path=model_path)
    obs, info = env.reset(seed=0)
    assert 0.0 < info["reward_potential"] <= 1.0
    cfg = make_config(
        env=["PushBall"], reward=["goal-image"], agent=["expert", "random"], seeds=[0], episodes=1, workers=0,
        out=tmp_path / "results.jsonl", report=False, reward_kwargs={"goal-image": {"model_path": str(model_path)}},
    )  # fmt: skip
    run_bench(cfg, show_progress=False)
    records = {r["run"]["agent"]: r for r in read_records(cfg.out_path)}
    assert {a: r["status"] for a, r in records.items()} == {"expert": "ok", "random": "ok"}
    assert records["expert"]["metrics"]["success"] == 1.0
    assert records["expert"]["env_kwargs"]["width"] == ds.meta.width  # declared by the plugin, merged by the bench


#: ``<name>._attr`` on an object that is an env (or its unwrapped base, a scratch twin, a planner's env)
_PRIVATE_ENV_ACCESS = re.compile(r"\b(env|base|unwrapped|scratch|twin|real_env|score_env|self\.env|self\.base|self\.scratch)\._[a-z]\w*")


def test_nothing_outside_the_env_layer_touches_private_env_state():
    offenders = []
    for folder in ("stagegym", "wrappers", "baselines"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel.startswith("stagegym/envs/") or rel.startswith("stagegym/templates/env"):
                continue  # the env layer itself (and the template task, which is one)
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if _PRIVATE_ENV_ACCESS.search(line) and "noqa: SLF001" not in line:
                    offenders.append(f"{rel}:{n}: {line.strip()}")
    assert not offenders, "private env attributes used outside stagegym/envs:\n" + "\n".join(offenders)


def test_the_grep_sees_a_private_access():
    assert _PRIVATE_ENV_ACCESS.search("x = env.unwrapped._elapsed")
    assert _PRIVATE_ENV_ACCESS.search("self.scratch._potential")
    assert not _PRIVATE_ENV_ACCESS.search("env.unwrapped.elapsed_steps")
    assert sys.modules["stagegym"] is stagegym
