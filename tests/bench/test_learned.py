"""The bench fits and judges learned rewards itself (stagegym.bench.learned): cached by content hash,
refit when the data or the config changes, held-out seeds disjoint, quality table first in the report."""

from __future__ import annotations

import json

import pytest
import torch

from stagegym.bench.config import make_config
from stagegym.bench.learned import needs_preparing, prepare, quality_rows, write_quality
from stagegym.bench.report import write_report
from stagegym.bench.run import plan_bench, run_bench
from stagegym.data import read_seed_ranges

torch.set_num_threads(1)


def _cfg(tmp_path, **kw):
    base = dict(env=["PushBall"], reward=["sparse", "stage-terminal"], agent=["expert"], seeds=[0], episodes=1, workers=0,
                out=tmp_path / "r" / "results.jsonl", logs=False, bootstrap_reps=100)  # fmt: skip
    base.update(kw)
    return make_config(**base)


def test_prepare_caches_by_content_and_refits_on_new_data_or_config(tmp_path):
    cache = tmp_path / "cache"
    cfg = plan_bench(_cfg(tmp_path)).config
    assert needs_preparing(cfg) == [("stagegym/PushBall-v0", "stage-terminal")]
    logs: list[str] = []
    kw = dict(cache=cache, demos=3, negatives=1, heldout_demos=2, heldout_negatives=1, ladder_episodes=0, log=logs.append)
    first = prepare(cfg, **kw)[("stagegym/PushBall-v0", "stage-terminal")]
    files = sorted(p.name for p in cache.iterdir())
    assert len([f for f in files if f.endswith(".h5")]) == 2 and "fitted" in logs[-1]
    train, held = sorted(cache.glob("demos-*.h5"))[0], sorted(cache.glob("heldout-*.h5"))[0]
    (lo, hi), = read_seed_ranges(train)
    assert all(s > hi for r in read_seed_ranges(held) for s in r)  # held-out seeds never the training ones
    assert first.quality["episodes"] == 3 and 0 <= first.quality["stage_accuracy"] <= 1
    mtime = first.model_path.stat().st_mtime_ns
    again = prepare(cfg, **kw)[("stagegym/PushBall-v0", "stage-terminal")]
    assert again.model_path == first.model_path and again.model_path.stat().st_mtime_ns == mtime and "cached" in logs[-1]
    assert sorted(p.name for p in cache.iterdir()) == files and again.quality == first.quality
    # more demonstrations: another training file, hence another model
    more = prepare(cfg, **{**kw, "demos": 4})[("stagegym/PushBall-v0", "stage-terminal")]
    assert more.model_path != first.model_path
    # another fit config on the same data: another model
    cfg2 = plan_bench(_cfg(tmp_path, reward_kwargs={"stage-terminal": {"fit": {"feature": "depth"}}})).config
    other = prepare(cfg2, **kw)[("stagegym/PushBall-v0", "stage-terminal")]
    assert other.model_path not in (first.model_path, more.model_path)
    assert not list(cache.glob(".*.tmp*"))  # no temporary file left behind


def test_grid_runs_on_the_fitted_model_and_the_report_shows_quality_first(tmp_path):
    cfg = plan_bench(_cfg(tmp_path)).config
    prepared = prepare(cfg, cache=tmp_path / "cache", demos=3, negatives=1, heldout_demos=2, heldout_negatives=1, ladder_episodes=0, log=lambda m: None)
    plan = plan_bench(cfg, models={k: v.model_path for k, v in prepared.items()})
    learned = [s for s in plan.runs if s.reward == "stage-terminal"]
    assert [s.reward_kwargs for s in learned] == [{"model_path": str(prepared[("stagegym/PushBall-v0", "stage-terminal")].model_path)}]
    result = run_bench(cfg, plan=plan, show_progress=False)
    assert not result.failed and len(result.new_records) == 2
    write_quality(prepared, cfg.report_path / "reward_quality.json")
    rep = write_report(result.out, reps=100)
    md = rep.markdown.read_text()
    assert md.index("## Learned rewards on held-out seeds") < md.index("## Performance and comparison")
    # the table's figure right under it, copied beside the report: reward and stage estimate per held-out kind
    figure = cfg.report_path / "quality-stage-terminal-PushBall.png"
    assert figure.is_file() and md.index("(quality-stage-terminal-PushBall.png)") < md.index("## Performance and comparison")
    assert prepared[("stagegym/PushBall-v0", "stage-terminal")].figure.suffix == ".png"
    # the rollout video of the learned-reward run carries the reward's stage estimate; the sparse one has none
    rollouts = {r["run"]["reward"]: r["rollout"] for r in result.new_records}
    learned_video, sparse_video = rollouts["stage-terminal"], rollouts["sparse"]
    assert len(learned_video["predicted_stage"]) == len(learned_video["true_stage"]) == learned_video["frames"]
    assert sparse_video["predicted_stage"] is None and sparse_video["true_stage"][-1] == 3  # the expert finishes
    assert sum(sparse_video["reward"]) == 3.0  # sparse: +1 per stage
    assert "(videos/PushBall-stage-terminal-expert.gif)" in md and "## Evaluation rollouts" in md
    header, rows = quality_rows(prepared)
    assert rep.quality_rows == rows and rows[0][:2] == ["PushBall", "stage-terminal"]
    assert json.loads((cfg.report_path / "reward_quality.json").read_text())[0]["reward"] == "stage-terminal"


def test_skip_leaves_agent_reward_pairs_out_and_the_quick_grid_has_the_learned_reward(tmp_path):
    from stagegym.bench.config import BenchConfig, expand

    quick = BenchConfig()
    assert quick.reward == ["sparse", "dense", "stage-terminal"] and quick.skip == ["cem-sim@stage-terminal"]
    assert quick.reward_kwargs["stage-terminal"]["fit"] == {"proprio": True, "proprio_head": True}
    cfg = make_config(env=["PushBall"], reward=["dense", "stage-terminal"], agent=["cem-sim", "random"], seeds=[0, 1], out=tmp_path / "r.jsonl")
    pairs = {(s.agent, s.reward) for s in expand(cfg)}
    assert pairs == {("cem-sim", "dense"), ("random", "dense"), ("random", "stage-terminal")}
    assert all("fit" not in s.reward_kwargs for s in expand(cfg))  # the fit table configures the bench's fit, not the wrapper
    assert len(expand(make_config(env=["PushBall"], reward=["dense", "stage-terminal"], agent=["cem-sim"], seeds=[0], skip=[""]))) == 2
    with pytest.raises(ValueError, match="AGENT@REWARD"):
        make_config(skip=["cem-sim"])


def test_quality_of_earlier_invocations_is_kept_and_a_pair_prepared_again_replaces_its_own(tmp_path):
    from stagegym.bench.learned import LearnedReward, read_quality

    path = tmp_path / "reward_quality.json"

    def entry(env, reward, acc):
        return LearnedReward(env, reward, tmp_path / f"{reward}-{env}.zip", {"stage_accuracy": acc}, {}, None)

    write_quality({("stagegym/Tetris-v0", "boda"): entry("stagegym/Tetris-v0", "boda", 0.4)}, path)
    write_quality({("stagegym/KitAssembly-v0", "boda"): entry("stagegym/KitAssembly-v0", "boda", 0.5)}, path)  # --env KitAssembly
    got = read_quality(path)
    assert sorted(got) == [("stagegym/KitAssembly-v0", "boda"), ("stagegym/Tetris-v0", "boda")]
    write_quality({("stagegym/Tetris-v0", "boda"): entry("stagegym/Tetris-v0", "boda", 0.9)}, path)  # refitted
    got = read_quality(path)
    assert len(got) == 2 and got[("stagegym/Tetris-v0", "boda")].quality["stage_accuracy"] == 0.9
    assert got[("stagegym/KitAssembly-v0", "boda")].quality["stage_accuracy"] == 0.5
