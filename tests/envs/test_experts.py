"""Scripted experts: success rates, stage order, and mistake modes that fail the stage they target."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from tests.conftest import ENV_IDS, play_expert, run_expert

MISTAKES = {
    "stagegym/Tetris-v0": ("slip", "drop"),
    "stagegym/KitAssembly-v0": ("let_go", "drop"),
    "stagegym/PushBall-v0": ("short", "knock"),
    "stagegym/PileLoading-v0": ("short", "dump", "raise_empty"),
    "stagegym/ClothFold-v0": ("miss", "drop", "short", "stay"),
    "stagegym/TemplateReach-v0": ("stop_short",),
}


def test_expert_succeeds_on_20_seeds(env_id):
    results = [run_expert(env_id, seed) for seed in range(20)]
    n_stages = gym.make(env_id).unwrapped.task.num_stages
    successes = sum(info["is_success"] for info, _ in results)
    assert successes >= 18, f"{env_id}: expert succeeded on {successes}/20 seeds"
    for info, events in results:
        # stage events fire once each, in order
        assert events == list(range(len(events)))
        if info["is_success"]:
            assert events == list(range(n_stages))


def test_noisy_expert_still_mostly_succeeds(env_id):
    successes = sum(run_expert(env_id, seed, noise=0.1)[0]["is_success"] for seed in range(10))
    assert successes >= 7, f"{env_id}: noisy expert succeeded on {successes}/10 seeds"


#: the cloth's physics, and so which folds hold, move with the CPU's floating point: the fold operator
#: succeeded on 95+ of these seeds on one machine and on 94 on another (the same mujoco); its failures
#: there are folds laid at 0.17-0.19 of the diagonal that spring back past the 0.2 the fold predicate allows
MIN_EXPERT_SUCCESSES = {"stagegym/ClothFold-v0": 90}


@pytest.mark.slow
def test_expert_succeeds_on_100_seeds(env_id):
    successes = sum(run_expert(env_id, seed)[0]["is_success"] for seed in range(100))
    need = MIN_EXPERT_SUCCESSES.get(env_id, 95)
    assert successes >= need, f"{env_id}: expert succeeded on {successes}/100 seeds (at least {need} expected)"


@pytest.mark.parametrize(("env_id", "mistake"), [(e, m) for e in ENV_IDS for m in MISTAKES[e]])
def test_mistake_fails_its_target_stage(env_id, mistake):
    env = gym.make(env_id)
    env.reset(seed=0)
    target = env.unwrapped.expert(mistake=mistake).target_stage
    for seed in range(6):
        info, events = run_expert(env_id, seed, mistake=mistake)
        assert not info["stages_done"][target], f"{mistake} seed {seed}: stage {target} should fail"
        # the stages before the targeted one are done correctly, so the failure is that stage's alone
        assert events == list(range(target)), (mistake, seed, events)


def test_knock_reaches_the_outcome_by_the_wrong_action():
    """The knock puts the ball on the target often, yet the push stage (which needs the arm behind the ball) fails."""
    on_target = 0
    for seed in range(8):
        u, info, _ = play_expert("stagegym/PushBall-v0", seed, mistake="knock")
        on_target += u._ball_err() <= 0.025
        assert not info["stages_done"][1]
    assert on_target >= 4


def test_tetris_drop_lands_block_near_outline_but_is_not_put_down():
    near = 0
    for seed in range(6):
        u, info, _ = play_expert("stagegym/Tetris-v0", seed, mistake="drop")
        near += math.dist(u.block_pos()[:2], u.target_pos()[:2]) < 0.03
        assert info["stages_done"].tolist() == [True, True, True, False]
    assert near >= 4


def test_unknown_mistake_and_joint_control_are_rejected():
    env = gym.make("stagegym/Tetris-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown mistake 'fumble'; choose from"):
        env.unwrapped.expert(mistake="fumble")
    joint = gym.make("stagegym/Tetris-v0", control="joint")
    joint.reset(seed=0)
    with pytest.raises(ValueError, match="control='ee'"):
        joint.unwrapped.expert()


def test_expert_noise_is_seeded_by_reset():
    def actions(seed):
        env = gym.make("stagegym/Tetris-v0")
        obs, _ = env.reset(seed=seed)
        ex = env.unwrapped.expert(noise=0.2)
        out = []
        for _ in range(10):
            a = ex.act(obs)
            out.append(a)
            obs, *_ = env.step(a)
        return np.stack(out)

    assert np.array_equal(actions(4), actions(4))
    assert not np.array_equal(actions(4), actions(5))
