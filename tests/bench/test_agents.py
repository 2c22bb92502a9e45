"""Agents as the bench sees them: through the ``stagegym.agents`` entry points, their class's ``cost``
and ``doc``, the reference agents of stagegym.baselines.reference, and the evaluator's Policy.reset."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

import stagegym  # noqa: F401 - registers the env ids
from stagegym.baselines.planning.config import CEMConfig
from stagegym.baselines.reference import ExpertAgent, RandomAgent
from stagegym.bench.agents import list_agents, load_agent_class, make_agent
from stagegym.bench.config import make_config
from stagegym.bench.execute import evaluate
from stagegym.bench.run import plan_bench
from stagegym import bench_cli
from stagegym.bench_cli import app
from stagegym.contracts import Budget
from stagegym.plugins import PluginError

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def env():
    e = gym.make("stagegym/PushBall-v0")
    yield e
    e.close()


def play(env, policy, seed: int, *, call_reset: bool) -> tuple[list[np.ndarray], dict]:
    obs, info = env.reset(seed=seed)
    if call_reset:
        policy.reset()
    actions = []
    while True:
        action = policy(obs)
        actions.append(np.asarray(action).copy())
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return actions, info


# ---------------------------------------------------------------------- loading
def test_agents_load_through_entry_points_and_module_paths():
    assert load_agent_class("random") is RandomAgent and load_agent_class("expert") is ExpertAgent
    assert load_agent_class("stagegym.baselines.reference:ExpertAgent") is ExpertAgent
    assert RandomAgent.cost == 0 and ExpertAgent.cost == 0
    assert RandomAgent.doc == "uniform random actions (lower bound)"
    assert ExpertAgent.doc == "the env's scripted expert (upper bound)"
    with pytest.raises(TypeError, match="not a subclass of stagegym.contracts.Agent"):
        load_agent_class("stagegym.bench.config:BenchConfig")
    with pytest.raises(PluginError, match="has no 'NoSuchAgent'"):
        load_agent_class("stagegym.baselines.reference:NoSuchAgent")
    with pytest.raises(TypeError, match=r"rejected kwargs \['speed'\].*Fix \[agent_kwargs\]"):
        make_agent("expert", speed=2)


def test_toml_tables_become_the_dataclasses_the_agent_takes():
    agent = make_agent("cem-sim", config={"population": 12, "elites": 3, "horizon": 4})
    assert isinstance(agent.config, CEMConfig)
    assert (agent.config.population, agent.config.elites, agent.config.horizon) == (12, 3, 4)
    assert agent.config.replan_every == CEMConfig().replan_every, "unset fields keep their defaults"


def test_runs_are_ordered_by_the_agent_class_cost(tmp_path):
    cfg = make_config(env=["PushBall"], reward=["dense"], agent=["random", "cem-sim", "expert"], seeds=[0, 1],
                      out=tmp_path / "r.jsonl", report=False)
    plan = plan_bench(cfg)
    assert load_agent_class("cem-sim").cost > 0
    # cem-sim's class costs more, so its runs start first; equal costs keep the grid's order
    assert [(s.agent, s.seed) for s in plan.runs] == [
        ("cem-sim", 0), ("cem-sim", 1), ("random", 0), ("random", 1), ("expert", 0), ("expert", 1)
    ]


def test_listing_shows_cost_doc_and_why_an_agent_does_not_import(monkeypatch):
    from importlib.metadata import EntryPoint

    from stagegym import plugins

    real = plugins.available

    def available(kind):
        eps = real(kind)
        if kind == "agents":
            eps["broken"] = EntryPoint("broken", "no_such_pkg.agents:Agent", "stagegym.agents")
        return eps

    monkeypatch.setattr(plugins, "available", available)
    rows = {r.name: r for r in list_agents()}
    assert (rows["expert"].cost, rows["expert"].doc, rows["expert"].imports) == (0, ExpertAgent.doc, True)
    assert rows["expert"].target == "stagegym.baselines.reference:ExpertAgent"
    assert rows["cem-sim"].cost == load_agent_class("cem-sim").cost
    assert not rows["broken"].imports and rows["broken"].cost is None
    assert "needs module no_such_pkg.agents" in rows["broken"].error
    monkeypatch.setattr(bench_cli, "console", Console(width=400))  # wide enough that no cell wraps
    out = " ".join(CliRunner().invoke(app, ["bench", "--list-agents"]).output.split())
    assert "uniform random actions (lower bound)" in out and "needs module no_such_pkg.agents" in out


# ---------------------------------------------------------------------- reference agents
def test_evaluator_resets_the_policy_after_every_env_reset(env):
    events: list[str] = []

    class Recorder:
        def reset(self) -> None:
            events.append(f"reset@{env.unwrapped.elapsed_steps}")

        def __call__(self, obs):
            events.append("act")
            return env.action_space.sample()

    result = evaluate(env, Recorder(), [11, 12, 13])
    resets = [i for i, e in enumerate(events) if e.startswith("reset")]
    assert len(resets) == 3 and all(events[i] == "reset@0" for i in resets), "once per episode, right after env.reset"
    lengths = [e["length"] for e in result["episodes"]]
    assert np.diff(resets).tolist() == [lengths[0] + 1, lengths[1] + 1], "each episode's actions follow its reset"
    # a plain function is a policy too
    assert evaluate(env, lambda obs: np.zeros(env.action_space.shape, env.action_space.dtype), [11])["metrics"]["eval_steps"] > 0


def test_expert_policy_makes_the_expert_at_reset_and_succeeds_every_episode(env):
    agent = make_agent("expert")
    agent.learn(lambda: env, budget=Budget(), seed=0)
    policy = agent.policy(env)
    for seed in (3, 4):  # a stale expert would aim at the previous episode's ball
        _, info = play(env, policy, seed, call_reset=True)
        assert info["is_success"], seed
    assert agent.stats == {"train_steps": 0.0} and agent.curve == []


def test_expert_policy_notices_a_new_episode_without_reset(env):
    policy = make_agent("expert").policy(env)
    for seed in (3, 4):  # reset() never called: the env's public episode counter gives it away
        _, info = play(env, policy, seed, call_reset=False)
        assert info["is_success"], seed


def test_noisy_expert_repeats_for_a_seed_and_varies_across_seeds(env):
    def actions(seed: int) -> np.ndarray:
        agent = ExpertAgent(noise=0.3)
        agent.learn(lambda: env, budget=Budget(), seed=seed)
        acts, _ = play(env, agent.policy(env), 7, call_reset=True)
        return np.stack(acts[:20])

    np.testing.assert_array_equal(actions(5), actions(5))
    assert not np.array_equal(actions(5), actions(6))


def test_random_policy_repeats_per_seed_and_differs_between_episodes(env):
    def two_episodes(seed: int) -> tuple[np.ndarray, np.ndarray]:
        agent = RandomAgent()
        agent.learn(lambda: env, budget=Budget(), seed=seed)
        policy = agent.policy(env)
        first, _ = play(env, policy, 1, call_reset=True)
        second, _ = play(env, policy, 1, call_reset=True)
        return np.stack(first[:10]), np.stack(second[:10])

    a1, a2 = two_episodes(0)
    b1, _ = two_episodes(0)
    np.testing.assert_array_equal(a1, b1)
    assert not np.array_equal(a1, a2), "reset keeps the stream going: episodes get fresh actions"
    low, high = env.action_space.low, env.action_space.high
    assert ((a1 >= low) & (a1 <= high)).all()


def test_bench_and_reference_agents_touch_no_private_env_attribute():
    files = [ROOT / "baselines" / "reference.py", *sorted((ROOT / "stagegym" / "bench").glob("*.py"))]
    pattern = re.compile(r"(env|unwrapped|base)\._[a-z]")
    hits = [f"{f.name}:{n}" for f in files for n, line in enumerate(f.read_text().splitlines(), 1) if pattern.search(line)]
    assert hits == []
