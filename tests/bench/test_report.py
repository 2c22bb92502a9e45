"""`stagegym report` and the statistics behind it, on synthetic records (no env is run here).

The IQM / bootstrap numbers are checked against values worked out by hand, for both the rliable
path and the numpy fallback.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from stagegym.bench.config import RunSpec
from stagegym.bench.metrics import interval_estimate, iqm, rliable_available, stratified_bootstrap
from stagegym.bench.methods import build_cells, load_results
from stagegym.bench.report import write_report
from stagegym.bench.store import append_record
from stagegym.bench_cli import app

ESTIMATORS = [False] + ([True] if rliable_available() else [])
PUSH, TETRIS = "stagegym/PushBall-v0", "stagegym/Tetris-v0"
STAGES = {PUSH: ["start_pose", "push", "retract"], TETRIS: ["catch", "pick_up", "move", "put_down"]}


# ---------------------------------------------------------------------- statistics
def test_iqm_by_hand():
    assert iqm(np.arange(1, 9)) == pytest.approx(4.5)  # drop 1,2 and 7,8: mean(3,4,5,6)
    # over runs *and* tasks: the 8 scores sorted are 0 .1 .3 .4 .5 .6 .9 1 -> mean(.3, .4, .5, .6)
    assert iqm(np.array([[0.0, 0.1], [0.5, 0.6], [0.9, 1.0], [0.3, 0.4]])) == pytest.approx(0.45)
    # ragged tasks pool too: 0 .5 1 1 1, n=5 cuts int(1.25)=1 from each side -> mean(.5, 1, 1)
    assert iqm([np.array([0.0, 1.0, 1.0, 1.0]), np.array([0.5])]) == pytest.approx(2.5 / 3)


@pytest.mark.parametrize("use_rliable", ESTIMATORS)
def test_stratified_bootstrap_by_hand(use_rliable):
    # each task's runs agree, so a resample *within tasks* always holds four 0.2s and four 0.8s: the
    # IQM of every resample is mean(0.2, 0.2, 0.8, 0.8) = 0.5 and the CI has no width. (Resampling
    # runs across tasks would mix the tasks and give a wide interval.)
    scores = np.array([[0.2, 0.8]] * 4)
    ivl = interval_estimate(scores, "iqm", reps=500, use_rliable=use_rliable)
    assert (ivl.point, ivl.low, ivl.high) == pytest.approx((0.5, 0.5, 0.5))
    assert ivl.method == ("rliable" if use_rliable else "numpy")
    # one task, runs {0, 1}: the resampled mean is 0 (p=1/4), 0.5 (1/2) or 1 (1/4), so the 2.5% and
    # 97.5% percentiles are 0 and 1
    ivl = interval_estimate(np.array([[0.0], [1.0]]), "mean", reps=2000, use_rliable=use_rliable)
    assert (ivl.point, ivl.low, ivl.high) == pytest.approx((0.5, 0.0, 1.0))


@pytest.mark.skipif(not rliable_available(), reason="rliable is not installed")
def test_numpy_bootstrap_matches_rliable():
    scores = np.random.default_rng(7).beta(2, 3, size=(10, 3))
    ours = interval_estimate(scores, "iqm", reps=4000, use_rliable=False)
    theirs = interval_estimate(scores, "iqm", reps=4000, use_rliable=True)
    assert ours.point == pytest.approx(theirs.point)
    assert ours.low == pytest.approx(theirs.low, abs=0.02) and ours.high == pytest.approx(theirs.high, abs=0.02)
    # and the interval of a mean has the textbook width, about +-1.96 standard errors
    x = np.random.default_rng(1).normal(size=400)
    ivl = stratified_bootstrap(x, "mean", reps=4000)
    se = x.std() / np.sqrt(x.size)
    assert ivl.high - ivl.low == pytest.approx(2 * 1.96 * se, rel=0.1)


def record(env: str, agent: str, reward: str, seed: int, stage_success: list[float], *, curve=None, status="ok", episodes=10,
           reward_kwargs=None) -> dict:
    spec = RunSpec(env, reward, agent, seed, 1000, 2, 60.0, episodes, reward_kwargs=reward_kwargs or {})
    rec = {
        "schema": "stagegym.bench/1",
        "key": spec.key,
        "run": spec.key_dict(),
        "config": {"agent": ["expert", "ppo"], "reward": ["dense"], "env": [PUSH, TETRIS], "seeds": [0, 1]},
        "version": {"stagegym": "0.1.0", "git_commit": "abc1234def", "git_dirty": False},
        "status": status,
        "timing": {"train_s": 1.0, "eval_s": 1.0, "total_s": 2.0},
    }
    if status != "ok":
        return {**rec, "error": "RuntimeError: boom"}
    rec.update(
        stages=STAGES[env],
        metrics={
            "success": stage_success[-1],
            "stage_success": stage_success,
            "stage_mean": float(np.mean(stage_success)),
            "mean_return": 1.0,
            "reward_spearman": 0.5,
            "return_spearman": None,
            "eval_steps_per_s": 1000.0,
        },
    )
    if curve:
        rec["curve"] = curve
    return rec


@pytest.fixture
def results(tmp_path) -> Path:
    path = tmp_path / "results.jsonl"
    rows = [
        record(PUSH, "expert", "dense", 0, [1.0, 1.0, 1.0]),
        record(PUSH, "expert", "dense", 1, [1.0, 1.0, 0.8]),
        record(TETRIS, "expert", "dense", 0, [1.0, 0.9, 0.9, 0.9]),
        record(TETRIS, "expert", "dense", 1, [1.0, 1.0, 1.0, 0.7]),
        record(PUSH, "ppo", "dense", 0, [0.6, 0.2, 0.0], curve=[{"env_steps": 500, "success": 0.0}, {"env_steps": 1000, "success": 0.1}]),
        record(PUSH, "ppo", "dense", 1, [0.4, 0.0, 0.0], curve=[{"env_steps": 500, "success": 0.0}, {"env_steps": 1000, "success": 0.3}]),
        record(TETRIS, "ppo", "dense", 0, [0.3, 0.1, 0.0, 0.0]),
        record(TETRIS, "ppo", "dense", 1, [0.0, 0.0, 0.0, 0.0], status="error"),  # a failed run
    ]
    for r in rows:
        append_record(path, r)
    return path


def _table(md: str, title: str) -> list[list[str]]:
    block = md.split(title, 1)[1].split("\n\n")[1]
    return [[c.strip() for c in line.strip("|").split("|")] for line in block.splitlines()]


needs_matplotlib = pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None, reason="matplotlib is not installed")


def _png_ok(path: Path) -> tuple[int, int]:
    from PIL import Image

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.format == "PNG"
        return im.size


@needs_matplotlib
def test_report_table1_layout_and_numbers(results, tmp_path):
    rep = write_report(results, tmp_path / "rep", reps=500)
    md = rep.markdown.read_text()
    table = _table(md, "## Performance and comparison (layout of BODA Table I)")
    assert table[0] == ["Meth.", "Task", "St. 1", "St. 2", "St. 3", "St. 4", "S. R.", "H. I."]
    body = table[2:]
    # methods in grid order, the name on its first row only (as in the paper), every task
    assert [r[:2] for r in body] == [["expert + dense", "PushBall"], ["", "Tetris"], ["ppo + dense", "PushBall"], ["", "Tetris"]]
    # stage rates pooled over seeds; PushBall has 3 stages, so St. 4 is '-'; S.R. = mean of the stage rates
    assert body[0][2:] == ["100.0%", "100.0%", "90.0%", "-", "96.7%", "no"]
    assert body[1][2:] == ["100.0%", "95.0%", "95.0%", "80.0%", "92.5%", "no"]
    assert body[2][2:] == ["50.0%", "10.0%", "0.0%", "-", "20.0%", "no"]
    assert body[3][2:] == ["30.0%", "10.0%", "0.0%", "0.0%", "10.0%", "no"], "the failed seed is left out"
    assert all(r[-1] == "no" for r in body), "no automated method needs human intervention"
    assert rep.n_ok == 7 and rep.n_failed == 1
    assert "## Failed runs" in md and "RuntimeError: boom" in md

    agg = _table(md, "## Aggregates across seeds and tasks")
    assert agg[0][:5] == ["Method", "Tasks", "Runs", "Success IQM [95% CI]", "S. R. IQM [95% CI]"]
    expert, ppo = agg[2], agg[3]
    # expert success per run: 1.0, 0.8 (PushBall), 0.9, 0.7 (Tetris) -> IQM of 4 = mean of the middle two
    assert expert[:3] == ["expert + dense", "2", "4"] and expert[3].startswith("85.0% [")
    # ppo: 3 runs (0, 0, 0) -> IQM 0 with a zero-width interval
    assert ppo[:4] == ["ppo + dense", "2", "3", "0.0% [0.0, 0.0]"]
    summary = json.loads(rep.summary.read_text())
    e = summary["methods"][0]["success"]
    assert e["point"] == pytest.approx(0.85) and e["low"] <= 0.85 <= e["high"] and 0.7 <= e["low"]

    names = {p.name for p in rep.images}
    assert names == {"table1.png", "stage_success.png", "aggregate.png", "learning_curves.png"}
    for p in rep.images:
        w, h = _png_ok(p)
        assert w > 200 and h > 100
    assert "![stage_success](stage_success.png)" in md


@needs_matplotlib
def test_report_without_curves_has_no_learning_curve_plot(tmp_path):
    path = tmp_path / "r.jsonl"
    append_record(path, record(PUSH, "expert", "dense", 0, [1.0, 1.0, 1.0]))
    rep = write_report(path, reps=200)
    assert rep.markdown.parent == tmp_path, "the report goes next to the results by default"
    assert {p.name for p in rep.images} == {"table1.png", "stage_success.png", "aggregate.png"}


def test_duplicates_count_once_and_a_later_success_clears_a_failure(tmp_path):
    path = tmp_path / "r.jsonl"
    append_record(path, record(PUSH, "expert", "dense", 0, [0.0, 0.0, 0.0], status="error"))
    append_record(path, record(PUSH, "expert", "dense", 0, [1.0, 0.5, 0.5]))
    append_record(path, record(PUSH, "expert", "dense", 0, [1.0, 1.0, 1.0]))
    with pytest.warns(UserWarning, match="more than once"):
        ok, failed = load_results(path)
    assert len(ok) == 1 and ok[0]["metrics"]["success"] == 1.0 and failed == []


def test_variants_of_a_method_are_not_pooled(tmp_path):
    path = tmp_path / "r.jsonl"
    a = record(PUSH, "ppo", "dense", 0, [1.0, 0.0, 0.0])
    b = record(PUSH, "ppo", "dense", 0, [1.0, 1.0, 0.0], episodes=20)
    append_record(path, a)
    append_record(path, b)
    rep = write_report(path, reps=200)
    assert [r[0] for r in rep.rows] == ["ppo + dense (episodes=10)", "ppo + dense (episodes=20)"]


def test_two_reward_models_in_one_file_are_two_methods(tmp_path):
    """Two stage-terminal models (reward_kwargs.model_path) with the same agent are different methods:
    pooled, their stage rates would average into a method that does not exist."""
    path = tmp_path / "r.jsonl"
    for seed in (0, 1):
        append_record(path, record(PUSH, "expert", "stage-terminal", seed, [1.0, 1.0, 1.0], reward_kwargs={"model_path": "a.npz"}))
        append_record(path, record(PUSH, "expert", "stage-terminal", seed, [1.0, 0.5, 0.0], reward_kwargs={"model_path": "b.npz"}))
    ok, _ = load_results(path)
    methods, _, cells = build_cells(ok)
    assert methods == ["expert + stage-terminal (reward.model_path=a.npz)", "expert + stage-terminal (reward.model_path=b.npz)"]
    assert cells[(methods[0], PUSH)].stage_rates().tolist() == [1.0, 1.0, 1.0]
    assert cells[(methods[1], PUSH)].stage_rates().tolist() == [1.0, 0.5, 0.0]
    assert [c.seeds for c in cells.values()] == [[0, 1], [0, 1]], "each method keeps its own two seeds"
    rep = write_report(path, reps=200)
    assert [r[0] for r in rep.rows] == methods and [r[-2] for r in rep.rows] == ["100.0%", "50.0%"]


@needs_matplotlib
def test_cli_report(results, tmp_path):
    out = tmp_path / "cli"
    res = CliRunner().invoke(app, ["report", str(results), "--out", str(out), "--reps", "200"])
    assert res.exit_code == 0, res.output
    assert "expert + dense" in res.output and "S. R." in res.output
    assert (out / "report.md").is_file() and (out / "table1.png").is_file()
    res = CliRunner().invoke(app, ["report", str(tmp_path / "missing.jsonl")])
    assert res.exit_code == 2 and "run `stagegym bench --out" in " ".join(res.output.split())
