"""`stagegym bench`: grid expansion, records, crash-safe resume, the Ray backend, names and flags.

The runs use the reference agents of stagegym.baselines.reference (random, expert), which need nothing
but the env, with 1-2 evaluation episodes, so the whole file takes well under a minute.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import warnings
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest
from typer.testing import CliRunner

from stagegym import plugins
from stagegym.bench.agents import make_agent
from stagegym.bench.config import DEFAULT_AGENTS, RunSpec, load_toml, make_config, parse_seeds
from stagegym.bench.run import CRASH_ENV_VAR, plan_bench, run_bench
from stagegym.bench.store import TruncatedRecordWarning, append_record, read_records
from stagegym.bench_cli import app
from stagegym.plugins import PluginError


def small_config(tmp_path: Path, **kw):
    base = dict(
        env=["PushBall"],
        reward=["sparse", "dense"],
        agent=["random", "expert"],
        seeds=[0, 1],
        episodes=2,
        workers=2,
        out=tmp_path / "results.jsonl",
        report=False,
    )
    base.update(kw)
    return make_config(**base)


def test_small_grid_writes_one_complete_record_per_run(tmp_path):
    cfg = small_config(tmp_path)
    result = run_bench(cfg, show_progress=False)
    records = read_records(cfg.out_path)
    assert len(records) == len(result.new_records) == 1 * 2 * 2 * 2
    assert len({r["key"] for r in records}) == 8, "every run has its own key"
    assert {(r["run"]["reward"], r["run"]["agent"], r["run"]["seed"]) for r in records} == {
        (rw, a, s) for rw in ("sparse", "dense") for a in ("random", "expert") for s in (0, 1)
    }
    for r in records:
        assert r["status"] == "ok", r.get("error")
        assert r["run"]["env"] == "stagegym/PushBall-v0" and r["run"]["episodes"] == 2
        assert r["run"]["budget"] == {"env_steps": cfg.env_steps, "planner_iterations": cfg.planner_iterations, "wall_time_s": cfg.wall_time_s}
        assert r["stages"] == ["start_pose", "push", "retract"]
        m = r["metrics"]
        assert len(m["stage_success"]) == 3 and 0 <= m["success"] <= 1
        assert m["stage_mean"] == pytest.approx(sum(m["stage_success"]) / 3)
        assert m["eval_steps"] == sum(e["length"] for e in r["episodes"]) and m["eval_steps_per_s"] > 0
        assert len(r["episodes"]) == 2 and len({e["seed"] for e in r["episodes"]}) == 2
        assert {"train_s", "eval_s", "total_s", "started", "finished"} <= set(r["timing"])
        assert r["version"]["stagegym"] and "git_commit" in r["version"]
        assert r["host"]["hostname"] and r["host"]["backend"] == "local"
        assert r["config"]["agent"] == ["random", "expert"] and r["config"]["seeds"] == [0, 1]
        assert json.loads(r["key"]) == r["run"]
    by = {(r["run"]["reward"], r["run"]["agent"], r["run"]["seed"]): r["metrics"] for r in records}
    for reward in ("sparse", "dense"):
        for seed in (0, 1):
            expert, rand = by[(reward, "expert", seed)], by[(reward, "random", seed)]
            assert expert["success"] == 1.0 and expert["success"] > rand["success"]
            assert expert["mean_return"] > rand["mean_return"]
    # the sparse reward pays 1 per stage; the dense reward's return is the potential gained (1 on success)
    assert by[("sparse", "expert", 0)]["mean_return"] == pytest.approx(3.0)
    assert by[("dense", "expert", 0)]["mean_return"] == pytest.approx(1.0, abs=0.05)


def test_resume_after_a_kill_loses_and_duplicates_nothing(tmp_path):
    out = tmp_path / "results.jsonl"
    args = ["bench", "--env", "PushBall", "--reward", "dense", "--agent", "random,expert", "--seeds", "0-2",
            "--episodes", "1", "--workers", "1", "--out", str(out), "--no-report", "--no-logs", "--quiet"]
    env = {**os.environ, CRASH_ENV_VAR: "1"}
    code = "from stagegym.bench_cli import app; app()"
    proc = subprocess.run([sys.executable, "-c", code, *args], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stdout + proc.stderr
    first = read_records(out)
    assert len(first) == 1, "the kill came right after the first record was written"
    # a write cut short by a kill or power loss: a partial last line
    with open(out, "ab") as fh:
        fh.write(b'{"schema": "stagegym.bench/1", "key": "{\\"agent\\": \\"exp')
    with pytest.warns(TruncatedRecordWarning):
        assert read_records(out) == first
    cfg = make_config(env=["PushBall"], reward=["dense"], agent=["random", "expert"], seeds=["0-2"], episodes=1,
                      workers=0, out=out, report=False, logs=False)
    with pytest.warns(TruncatedRecordWarning, match="cut it off"):
        result = run_bench(cfg, show_progress=False)
    assert result.already_done == 1 and len(result.new_records) == 5
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the file was repaired: no warning any more
        records = read_records(out)
    assert len(records) == 6
    assert len({r["key"] for r in records}) == 6, "no run recorded twice"
    assert {s.key for s in plan_bench(cfg).runs} == {r["key"] for r in records}, "no run lost"
    assert records[0] == first[0], "finished records are never rewritten"
    assert out.read_bytes().endswith(b"\n") and all(json.loads(ln) for ln in out.read_bytes().splitlines())
    # a second resume has nothing to do
    again = run_bench(cfg, show_progress=False)
    assert again.new_records == [] and again.already_done == 6
    # without resume, an existing file is not appended to silently
    with pytest.raises(FileExistsError, match="--resume"):
        plan_bench(make_config(env=["PushBall"], agent=["random"], seeds=[0], out=out, resume=False))


def test_reader_tolerates_damage(tmp_path):
    from tests.bench.test_report import PUSH, record

    path = tmp_path / "r.jsonl"
    recs = [record(PUSH, "expert", "dense", seed, [1.0, 1.0, 1.0], status="error" if seed == 3 else "ok") for seed in range(4)]
    seeds = lambda records: [r["run"]["seed"] for r in records]  # noqa: E731
    append_record(path, {**recs[0], "x": float("nan")})
    append_record(path, recs[1])
    assert seeds(read_records(path)) == [0, 1]
    assert read_records(path)[0]["x"] is None, "NaN is stored as null (strict JSON)"
    # complete JSON lacking only its newline is kept, and the newline is restored on repair
    with open(path, "ab") as fh:
        fh.write(json.dumps(recs[2]).encode())
    assert seeds(read_records(path, repair=True)) == [0, 1, 2]
    append_record(path, recs[3])
    assert seeds(read_records(path)) == [0, 1, 2, 3]
    # a corrupt line in the middle is skipped with a warning, the rest still reads
    data = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(data[0] + b"garbage\n" + b"".join(data[1:]))
    with pytest.warns(UserWarning, match="not a JSON record"):
        assert seeds(read_records(path)) == [0, 1, 2, 3]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (pip install ray)")
def test_ray_backend_runs_the_same_grid(tmp_path):
    cfg = small_config(tmp_path, reward=["dense"], agent=["expert"], backend="ray", workers=2, episodes=1, logs=False)
    result = run_bench(cfg, show_progress=False)
    records = read_records(cfg.out_path)
    assert len(records) == 2 and {r["run"]["seed"] for r in records} == {0, 1}
    assert all(r["status"] == "ok" and r["host"]["backend"] == "ray" and r["metrics"]["success"] == 1.0 for r in records)
    assert not result.failed


def test_unknown_names_list_the_known_ones(tmp_path):
    with pytest.raises(ValueError, match="known: .*stagegym/Tetris-v0"):
        plan_bench(small_config(tmp_path, env=["Nope"]))
    with pytest.raises(ValueError, match=r"registered: \[.*'dense', 'sparse'"):
        plan_bench(small_config(tmp_path, reward=["nope"]))
    with pytest.raises(PluginError, match="unknown agent 'nope'; registered: .*expert.*random"):
        plan_bench(small_config(tmp_path, agent=["nope"]))
    with pytest.raises(PluginError, match="needs module no_such_pkg.agents"):
        plan_bench(small_config(tmp_path, agent=["no_such_pkg.agents:Agent"]), allow_import=True)


def test_default_grid_skips_agents_that_do_not_import(tmp_path, monkeypatch):
    real = plugins.available

    def available(kind):
        eps = real(kind)
        if kind == "agents":
            eps["cem-sim"] = EntryPoint("cem-sim", "no_such_pkg.cem:CEMAgent", "stagegym.agents")
        return eps

    monkeypatch.setattr(plugins, "available", available)
    monkeypatch.chdir(tmp_path)
    plan = plan_bench(make_config(agent=list(DEFAULT_AGENTS)))
    assert "cem-sim" in plan.skipped_agents and "no_such_pkg.cem" in plan.skipped_agents["cem-sim"]
    assert {s.agent for s in plan.runs} >= {"expert", "random"} and "cem-sim" not in {s.agent for s in plan.runs}
    assert plan.config.out_path == Path("runs/quick/results.jsonl")
    # asked for by name, the same agent is an error that says how to fix it
    with pytest.raises(PluginError, match="Or drop 'cem-sim' from --agent"):
        plan_bench(make_config(agent=["cem-sim", "random"]))


def test_config_precedence_lists_and_overrides(tmp_path):
    toml = tmp_path / "grid.toml"
    toml.write_text(
        'name = "g"\nenv = ["PushBall", "Tetris"]\nagent = ["expert"]\nseeds = ["0-2", 5]\nepisodes = 3\n'
        '[agent_overrides.expert]\nepisodes = 7\n[agent_kwargs.expert]\nnoise = 0.05\n'
    )
    cfg = make_config(load_toml(toml), episodes=4, reward=["dense,sparse"], seeds=None)
    assert cfg.name == "g" and cfg.env == ["PushBall", "Tetris"] and cfg.reward == ["dense", "sparse"]
    assert cfg.seeds == [0, 1, 2, 5] and cfg.episodes == 4, "flags override the file, None flags do not"
    plan = plan_bench(dataclass_out(cfg, tmp_path))
    assert len(plan.runs) == 2 * 2 * 1 * 4
    assert all(s.episodes == 7 and s.agent_kwargs == {"noise": 0.05} for s in plan.runs)
    assert make_agent("expert", **plan.runs[0].agent_kwargs).noise == 0.05
    bad = tmp_path / "bad.toml"
    bad.write_text("enviroment = ['PushBall']\n")
    with pytest.raises(ValueError, match="unknown keys.*enviroment"):
        load_toml(bad)
    assert parse_seeds(["3", "0-1,7"]) == [3, 0, 1, 7]
    with pytest.raises(ValueError, match="ranges like 0-4"):
        parse_seeds(["x"])


def dataclass_out(cfg, tmp_path):
    import dataclasses

    return dataclasses.replace(cfg, out=tmp_path / "g.jsonl")


def test_run_key_covers_what_makes_a_run_different():
    a = RunSpec("stagegym/PushBall-v0", "dense", "ppo", 0, 100, 2, 60.0, 5)
    assert a.key == RunSpec("stagegym/PushBall-v0", "dense", "ppo", 0, 100, 2, 60.0, 5).key
    for other in (
        RunSpec("stagegym/PushBall-v0", "dense", "ppo", 1, 100, 2, 60.0, 5),
        RunSpec("stagegym/PushBall-v0", "dense", "ppo", 0, 200, 2, 60.0, 5),
        RunSpec("stagegym/PushBall-v0", "dense", "ppo", 0, 100, 2, 60.0, 6),
        RunSpec("stagegym/PushBall-v0", "dense", "ppo", 0, 100, 2, 60.0, 5, agent_kwargs={"eval_freq": 10}),
    ):
        assert other.key != a.key


@pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None, reason="matplotlib is not installed")
def test_cli_bench_runs_a_grid_and_writes_the_report(tmp_path):
    out = tmp_path / "cli" / "results.jsonl"
    res = CliRunner().invoke(app, ["bench", "--env", "PushBall", "--reward", "dense", "--agent", "expert", "--agent", "random",
                                   "--seeds", "0", "--episodes", "1", "--workers", "0", "--out", str(out), "--bootstrap-reps", "200"])
    assert res.exit_code == 0, res.output
    assert "expert + dense" in res.output and "H. I." in res.output
    assert len(read_records(out)) == 2 and (out.parent / "report.md").is_file() and (out.parent / "table1.png").is_file()
    # the same command again resumes: nothing to run
    res = CliRunner().invoke(app, ["bench", "--env", "PushBall", "--reward", "dense", "--agent", "expert,random",
                                   "--seeds", "0", "--episodes", "1", "--workers", "0", "--out", str(out), "--no-report"])
    assert res.exit_code == 0 and "2/2 runs already recorded" in " ".join(res.output.split())
    res = CliRunner().invoke(app, ["bench", "--env", "Nope"])
    assert res.exit_code == 2 and "unknown env 'Nope'; known:" in " ".join(res.output.split())
    if importlib.util.find_spec("tomli_w"):
        res = CliRunner().invoke(app, ["bench", "--print-config", "--episodes", "9"])
        assert res.exit_code == 0 and "episodes = 9" in res.output
