"""The env kwargs a reward needs (RewardPlugin.required_env_kwargs) are merged into every env of a run,
so a grid file need not repeat them, and a grid that contradicts them fails before any run starts."""

from __future__ import annotations

import gymnasium as gym
import pytest

from stagegym.bench.config import make_config
from stagegym.bench.execute import execute_run, merge_env_kwargs, run_env_kwargs
from stagegym.bench.run import plan_bench
from stagegym.contracts import RewardPlugin
from stagegym.wrappers import base as wrappers_base

#: what the fake pixel reward's env saw, per wrap call
SEEN: list[dict] = []


def _wrap(env, **kwargs):
    SEEN.append({"obs_mode": env.unwrapped.obs_mode, "width": env.unwrapped.width, "kwargs": kwargs})
    return wrappers_base.dense_reward(env)


PIXELS = RewardPlugin("pixel-fake", _wrap, env_kwargs=lambda **kw: {"obs_mode": "pixels", "width": 64})


@pytest.fixture
def fake_reward(monkeypatch):
    """`dense` resolves to the fake pixel reward (registered names stay valid for the grid)."""
    real = wrappers_base.load_reward_plugin
    monkeypatch.setattr(wrappers_base, "load_reward_plugin", lambda name: PIXELS if name == "dense" else real(name))
    SEEN.clear()


def test_merge_adds_what_the_reward_needs_and_keeps_the_rest():
    required = PIXELS.required_env_kwargs(model_path="m.npz")
    assert required == {"obs_mode": "pixels", "width": 64}
    assert merge_env_kwargs({"height": 48}, required, reward="pixel-fake") == {"height": 48, "obs_mode": "pixels", "width": 64}
    assert merge_env_kwargs({"width": 64, "control": "ee"}, required, reward="pixel-fake") == {
        "width": 64, "control": "ee", "obs_mode": "pixels"
    }, "a user value that agrees is fine"
    assert merge_env_kwargs({"width": 128}, {}, reward="sparse") == {"width": 128}, "a reward that needs nothing changes nothing"


def test_a_conflict_names_the_kwarg_both_values_and_the_fix():
    with pytest.raises(ValueError, match=r"env kwarg 'width' conflicts: the grid's env_kwargs set 128, but reward 'pixel-fake'.* needs 64\. Drop 'width'"):
        merge_env_kwargs({"width": 128, "obs_mode": "pixels"}, PIXELS.required_env_kwargs(), reward="pixel-fake")


def test_plan_rejects_a_conflicting_grid_before_running(fake_reward, tmp_path):
    assert run_env_kwargs({}, "dense", {}) == {"obs_mode": "pixels", "width": 64}
    cfg = make_config(env=["PushBall"], reward=["sparse", "dense"], agent=["random"], seeds=[0], out=tmp_path / "r.jsonl",
                      env_kwargs={"obs_mode": "state"}, report=False)
    with pytest.raises(ValueError, match="'obs_mode' conflicts.*'state'.*'dense'.*'pixels'"):
        plan_bench(cfg)
    assert not cfg.out_path.exists()


def test_the_run_env_gets_the_reward_kwargs_without_the_grid_repeating_them(fake_reward, tmp_path):
    cfg = make_config(env=["PushBall"], reward=["dense"], agent=["random"], seeds=[0], episodes=1, workers=0,
                      out=tmp_path / "r.jsonl", report=False, logs=False)
    plan = plan_bench(cfg)
    (spec,) = plan.todo
    rec = execute_run(spec, backend="inline")
    assert rec["status"] == "ok", rec.get("error")
    assert SEEN and all(s["obs_mode"] == "pixels" and s["width"] == 64 for s in SEEN), "every env of the run"
    assert rec["env_kwargs"] == {"obs_mode": "pixels", "width": 64}, "the record says what gym.make got"
    assert rec["run"]["env_kwargs"] == {}, "the run key stays what the grid asked for, so resume is unchanged"


def test_agent_budget_extras_reach_the_agent_and_the_run_key():
    """``[agent_overrides.bc.extras] demos = 2`` becomes Budget.extras of that agent's runs only."""
    from stagegym.baselines.bc import BCAgent
    from stagegym.bench.config import expand, make_config
    from stagegym.contracts import Budget

    cfg = make_config(env=["PushBall"], reward=["dense"], agent=["bc", "random"], seeds=[0],
                      agent_overrides={"bc": {"extras": {"demos": 2}}})  # fmt: skip
    specs = {s.agent: s for s in expand(cfg)}
    assert specs["bc"].budget["extras"] == {"demos": 2} and "extras" not in specs["random"].budget
    assert '"extras":{"demos":2}' in specs["bc"].key
    with pytest.raises(ValueError, match=r"extras must be a table"):
        make_config(env=["PushBall"], agent=["bc"], agent_overrides={"bc": {"extras": 3}})
    agent = BCAgent(episodes=5, epochs=1)
    agent.learn(lambda: gym.make("stagegym/PushBall-v0"), budget=Budget(extras={"demos": 2}), seed=0)
    assert agent.stats["demos"] == 2.0
