"""benchmarks/reward_quality.py: its --set options are checked and its labelled rows kept apart in the table."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "reward_quality.py"


@pytest.fixture(scope="module")
def rq():
    spec = importlib.util.spec_from_file_location("reward_quality_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_set_options_are_parsed_and_checked(rq):
    assert rq.parse_overrides(["hmm_advance=0.2", "hmm_floor=0.05", "stage_reward=hard"]) == {"hmm_advance": 0.2, "hmm_floor": 0.05, "stage_reward": "hard"}
    assert rq.parse_overrides([]) == {}
    with pytest.raises(SystemExit, match="expected KEY=VALUE"):
        rq.parse_overrides(["hmm_advance"])
    with pytest.raises(SystemExit, match="--set no_such_field: not a StageTerminalConfig field"):
        rq.parse_overrides(["no_such_field=1"])
    with pytest.raises(SystemExit, match="feature, classifier and proprio are the cells"):
        rq.parse_overrides(["classifier=svm"])
    with pytest.raises(SystemExit, match=r"--set: hmm_advance=1.5 must be None"):
        rq.parse_overrides(["hmm_advance=1.5"])


def _row(env, clf, acc, **extra):
    return {"env": env, "feature": "hog", "classifier": clf, "proprio": False, "stage_accuracy": acc, "voc": 0.9, "auroc_min": 1.0,
            "expert_above_all": True, "kendall": 0.5, "epic": 0.3, **extra}  # fmt: skip


def test_labelled_rows_sit_beside_the_plain_ones(rq, tmp_path):
    jsonl = tmp_path / "q.jsonl"
    rows = [_row("Tetris", "svm", 0.80, label="stage HMM 0.2", options={"hmm_advance": 0.2}), _row("Tetris", "svm", 0.75), _row("PushBall", "rf", 0.5)]
    jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows))
    rq.write_markdown(jsonl, tmp_path / "q.md")
    table = [line for line in (tmp_path / "q.md").read_text().splitlines() if line.startswith("| PushBall") or line.startswith("| Tetris")]
    assert table == [
        "| PushBall | hog | rf | 50.0 | 0.90 | 1.00 | yes | 0.50 | 0.30 |",
        "| Tetris | hog | svm | 75.0 | 0.90 | 1.00 | yes | 0.50 | 0.30 |",
        "| Tetris | hog, stage HMM 0.2 | svm | 80.0 | 0.90 | 1.00 | yes | 0.50 | 0.30 |",
    ]


def test_proprio_head_is_checked_as_the_proprio_cells_use_it(rq):
    # the --proprio cells set proprio=True themselves, so proprio_head passes the check there
    assert rq.parse_overrides(["proprio_head=true"]) == {"proprio_head": True}
    with pytest.raises(SystemExit, match="proprio_head=1 must be True or False"):
        rq.parse_overrides(["proprio_head=1"])
