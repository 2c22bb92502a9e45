"""In-memory demonstrations (record_rollouts, Dataset.from_episodes): the same episodes as a file's."""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import gymnasium as gym
import numpy as np
import pytest

import stagegym  # noqa: F401
from stagegym.data import DatasetError, DatasetWriter, Dataset, collect, load, record_rollouts

ENV = "stagegym/PushBall-v0"
PIXELS = partial(gym.make, ENV, obs_mode="pixels+state", depth=True, width=64, height=64)
STATE = partial(gym.make, ENV)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A file of 2 expert episodes and the same episodes recorded in memory (same seeds, noise, cap)."""
    path = tmp_path_factory.mktemp("rollouts") / "push.h5"
    collect(ENV, 2, 0, path, seed=10, noise=0.05, max_steps=50, progress=False)
    memory = record_rollouts(PIXELS, 2, seed=10, noise=0.05, max_steps=50, depth=True)
    return load(path), memory


def test_in_memory_episodes_equal_the_recorded_file(recorded):
    disk, memory = recorded
    assert memory.path is None and memory.complete and len(memory) == len(disk) == 2
    assert (memory.meta.env_id, memory.meta.size, memory.meta.camera, memory.meta.stage_names) == (
        disk.meta.env_id, disk.meta.size, disk.meta.camera, disk.meta.stage_names,
    )  # fmt: skip
    for a, b in zip(disk, memory):
        assert (a.id, a.kind, a.seed, a.success) == (b.id, b.kind, b.seed, b.success)
        for name in ("stage", "terminal", "stage_completed", "stages_done", "actions", "rewards", "terminations", "truncations"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for name in ("pixels", "depth", "state"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_shapes_kinds_and_labels_from_a_state_env():
    """A state env records camera frames through ``camera_frame()``: the pixels of a pixel env's episode."""
    data = record_rollouts(STATE, ["expert", "mistake:knock", "random"], seed=3, noise=0.0, max_steps=60)
    assert [ep.kind for ep in data] == ["expert", "mistake:knock", "random"]
    assert [ep.seed for ep in data] == [3, 4, 5] and [ep.id for ep in data] == [0, 1, 2]
    assert data.kinds() == {"expert": 1, "mistake:knock": 1, "random": 1}
    for ep in data:
        t = ep.num_steps
        assert ep.pixels.shape == (t + 1, 64, 64, 3) and ep.pixels.dtype == np.uint8
        assert ep.state.shape == (t + 1, 37) and ep.depth is None
        assert ep.actions.shape == (t, 5) and ep.stage.shape == (t + 1,) and ep.stages_done.shape == (t + 1, 3)
        assert ep.progress[0] == 0.0 and ep.progress[-1] == 1.0
    assert data[2].num_steps == 60 and data[2].truncations[-1]  # cut by max_steps: a truncation
    pix = record_rollouts(PIXELS, ["random"], seed=5, max_steps=60)
    np.testing.assert_array_equal(pix[0].pixels, data[2].pixels)
    np.testing.assert_array_equal(pix[0].stage, data[2].stage)
    # frames and transitions line up with the episodes
    fr = data.frames(keys=("pixels", "state"))
    assert len(fr) == data.total_frames and fr.episode.tolist() == sum(([ep.id] * ep.num_frames for ep in data), [])
    tr = data.transitions()
    assert len(tr) == sum(ep.num_steps for ep in data)
    np.testing.assert_array_equal(tr.next_obs[: data[0].num_steps], data[0].state[1:])


def test_state_only_successful_experts_and_step_budget():
    data = record_rollouts(STATE, 2, seed=0, noise=0.1, pixels=False)
    assert all(ep.pixels is None and ep.success for ep in data)
    assert data.expert().kinds() == {"expert": 2}
    budget = record_rollouts(STATE, ["expert", "random", "random"], seed=0, noise=0.1, pixels=False, step_budget=60)
    assert sum(ep.num_steps for ep in budget) == 60 and len(budget) == 2  # the random episode is cut, the last never starts
    assert budget[1].truncations[-1]


def test_errors_say_what_to_do(tmp_path):
    with pytest.raises(ValueError, match="unknown episode kind 'expret'"):
        record_rollouts(STATE, ["expret"])
    with pytest.raises(ValueError, match="depth=True needs an env made with depth=True"):
        record_rollouts(STATE, 1, depth=True)
    with pytest.raises(RuntimeError, match="lower `noise`"):
        record_rollouts(STATE, 1, noise=5.0, max_tries=1, pixels=False)
    data = record_rollouts(STATE, 1, seed=0, pixels=False)
    with pytest.raises(DatasetError, match="ids must be unique"):
        Dataset.from_episodes(data.meta, [data[0], data[0]])
    with pytest.raises(DatasetError, match="record with pixels=True"):
        with DatasetWriter(tmp_path / "x.h5", replace(data.meta, env_kwargs={})) as writer:
            writer.write(data[0])
    pixel_only = record_rollouts(partial(gym.make, ENV, obs_mode="pixels"), 1, seed=0, max_steps=5, successful_only=False)
    with pytest.raises(DatasetError, match="obs_mode 'state' or 'pixels\\+state'"):
        pixel_only.transitions()
