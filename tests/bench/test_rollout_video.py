"""The report's rollout videos (stagegym.bench.rollout_video): frames with reward and stage curves under
them and a moving cursor, one video per method and task (the lowest seed's run)."""

from __future__ import annotations

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest

import stagegym  # noqa: F401
from stagegym.baselines.reference import ExpertAgent
from stagegym.bench.config import make_config
from stagegym.bench.execute import evaluate
from stagegym.bench.rollout_video import HEIGHT, STRIP_HEIGHT, WIDTH, RolloutRecorder, video_stem
from stagegym.bench.run import plan_bench, with_videos


def _cursor_column(frame: np.ndarray, other: np.ndarray) -> int:
    """The x of the dark cursor in the curves strip of ``frame``: the column that is dark in it and not in
    ``other`` (a frame of another step; the axes' own dark lines are in both)."""

    def dark(f: np.ndarray) -> np.ndarray:
        return (f[HEIGHT:].astype(int).sum(axis=2) < 150).sum(axis=0)

    return int(np.argmax(dark(frame) - dark(other)))


def test_recorder_writes_frames_over_curves_with_a_moving_cursor(tmp_path):
    env = gym.make("stagegym/PushBall-v0", reward_type="dense")
    recorder = RolloutRecorder()
    out = evaluate(env, ExpertAgent().policy(env), [1000, 1001], recorder=recorder)
    env.close()
    steps = out["episodes"][0]["length"]
    assert out["episodes"][0]["success"]
    # only the first episode is recorded: reset frame + one per step
    assert len(recorder.frames) == steps + 1 and recorder.true_stage[0] == 0 and recorder.true_stage[-1] == 3
    assert recorder.predicted == [None] * (steps + 1)  # the dense reward estimates no stage
    np.testing.assert_allclose(sum(recorder.rewards), out["episodes"][0]["return"], rtol=1e-6)
    paths = recorder.write(tmp_path, "push", title="expert on dense")
    video = iio.imread(paths["mp4"])
    assert video.shape == (steps + 1, HEIGHT + STRIP_HEIGHT, WIDTH, 3) and paths["frames"] == steps + 1
    gif = iio.imread(paths["gif"])
    assert len(gif) == len(range(0, steps + 1, 4)) and gif.shape[1:3] == (HEIGHT + STRIP_HEIGHT, WIDTH)
    # the camera on top changes as the arm moves; the cursor below walks left to right
    assert np.abs(video[0, :HEIGHT].astype(int) - video[-1, :HEIGHT].astype(int)).mean() > 1.0
    xs = [_cursor_column(video[0], video[-1]), _cursor_column(video[steps // 2], video[0]), _cursor_column(video[-1], video[0])]
    assert xs[0] < xs[1] < xs[2] and xs[2] - xs[0] > WIDTH // 2
    assert paths["predicted_stage"] is None and paths["true_stage"] == recorder.true_stage


def test_recorder_keeps_a_learned_rewards_stage_estimate(tmp_path):
    env = gym.make("stagegym/PushBall-v0")
    recorder = RolloutRecorder()
    _, info = env.reset(seed=0)
    recorder.reset(env, {**info, "reward_stage": 0})
    for k in (0, 1, 2):
        _, _, _, _, info = env.step(np.zeros(5, np.float32))
        recorder.step(env, 0.1 * k, {**info, "reward_stage": k})
    env.close()
    out = recorder.write(tmp_path, "fake", title="t")
    assert out["predicted_stage"] == [0, 0, 1, 2] and out["true_stage"] == [0, 0, 0, 0] and out["reward"] == [0.0, 0.0, 0.1, 0.2]
    with pytest.raises(ValueError, match="no frames recorded"):
        RolloutRecorder().write(tmp_path, "empty", title="t")


def test_one_video_per_method_and_task_on_the_lowest_seed(tmp_path):
    cfg = make_config(env=["PushBall"], reward=["dense"], agent=["expert", "random"], seeds=[3, 1, 2], episodes=1, workers=0,
                      out=tmp_path / "r.jsonl")  # fmt: skip
    plan = plan_bench(cfg)
    marked = with_videos(plan.todo, plan.runs, plan.config)
    chosen = sorted((s.agent, s.seed) for s in marked if s.video_dir)
    assert chosen == [("expert", 1), ("random", 1)]
    assert {s.video_dir for s in marked if s.video_dir} == {str(tmp_path / "videos")}
    assert [s.key for s in marked] == [s.key for s in plan.todo]  # the video folder is not part of a run's key
    off = make_config(env=["PushBall"], reward=["dense"], agent=["expert"], seeds=[0], videos=False, out=tmp_path / "r2.jsonl")
    plan = plan_bench(off)
    assert all(s.video_dir is None for s in with_videos(plan.todo, plan.runs, plan.config))
    assert video_stem("stagegym/PushBall-v0", "stage-terminal", "my.mod:Agent") == "PushBall-stage-terminal-my.mod.Agent"
