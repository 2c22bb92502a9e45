"""CEM-sim with its candidates stepped together (CEMConfig.threads != 1, stagegym.envs.batched_sim): the
same scores and plans as stepping them one after another, and the threads go away."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

from stagegym.baselines.planning import CEMConfig, CEMPlanner
from stagegym.envs.batched_sim import BatchedSim

SMALL = dict(population=10, elites=3, iterations=2, horizon=6, replan_every=2)


def _plans(env_id: str, threads: int, steps: int, **config) -> tuple[list[float], np.ndarray, np.ndarray]:
    env = gym.make(env_id, reward_type="dense")
    planner = CEMPlanner(env, CEMConfig(**{**SMALL, **config, "threads": threads}))
    obs, _ = env.reset(seed=4)
    scores, actions = [], []
    for _ in range(steps):
        action = planner(obs)
        actions.append(action)
        if planner.last_plan is not None:
            scores.append(planner.last_plan.best_score)
        obs, *_ = env.step(action)
    state = env.unwrapped.get_state()
    planner.close()
    return scores, np.array(actions), state


@pytest.mark.parametrize(
    ("env_id", "config"),
    [
        ("stagegym/PushBall-v0", {}),
        ("stagegym/Tetris-v0", {"scoring": "terminal"}),
        ("stagegym/KitAssembly-v0", {"stagewise": True}),
        ("stagegym/PushBall-v0", {"reward": "sparse", "discount": 0.9}),
    ],
)
def test_batched_candidates_give_the_same_plans(env_id, config):
    one = _plans(env_id, 1, 6, **config)
    two = _plans(env_id, 2, 6, **config)
    assert one[0] == two[0]  # best scores of every plan, exactly
    np.testing.assert_array_equal(one[1], two[1])
    np.testing.assert_array_equal(one[2], two[2])


def test_batched_scores_with_a_callable_reward_match():
    env = gym.make("stagegym/PushBall-v0")
    env.reset(seed=1)

    def reward(obs, info):
        return float(obs[15]) - 0.1 * float(info["stage"])

    root = env.unwrapped.get_state()
    cands = np.random.default_rng(0).uniform(-1, 1, (7, 5, 5))
    seq = CEMPlanner(env, CEMConfig(**SMALL, reward=reward))
    par = CEMPlanner(env, CEMConfig(**SMALL, reward=reward, threads=2))
    s1, n1 = seq.score(root, cands)
    s2, n2 = par.score(root, cands)
    np.testing.assert_array_equal(s1, s2)
    assert n1 == n2
    np.testing.assert_array_equal(env.unwrapped.get_state(), root)  # the real env is untouched
    par.close()


def test_batched_sim_matches_simulate_and_closes():
    env = gym.make("stagegym/Tetris-v0").unwrapped
    env.reset(seed=2)
    root = env.get_state()
    before = len(os.listdir("/proc/self/task"))
    sim = BatchedSim(env, 3, num_threads=2)
    assert sim.num_threads == 2
    assert len(os.listdir("/proc/self/task")) == before + 1  # MuJoCo's pool: the caller and one more
    twin = env.copy()
    acts = np.random.default_rng(1).uniform(-1, 1, (12, 3, 5))
    sim.set_state(root)
    for i in range(3):
        twin.set_state(root)
        for t in range(12):
            expected = twin.simulate(acts[t, i])
            got = sim.simulate(acts[t, i : i + 1], np.array([i]))
            assert (got[0][0], got[1][0], got[2][0]) == tuple(expected)
        np.testing.assert_array_equal(sim.envs[i].get_state(), twin.get_state())
    sim.simulate(acts[0], None)
    sim.close()
    assert sim.threads_alive == 0 and len(os.listdir("/proc/self/task")) == before
    with pytest.raises(RuntimeError, match="closed"):
        sim.simulate(acts[0], None)
    with pytest.raises(ValueError, match="threads"):
        CEMConfig(threads=2, lean=False).validate()


def test_batched_sim_without_sync_keeps_stages_and_potentials_and_syncs_on_demand():
    """Push a Ball's twins track their stages on the batch's rows: with ``sync=False`` their MjData stay behind
    while stage and potential stay exact; ``sync()`` brings the MjData up to the single env's."""
    env = gym.make("stagegym/PushBall-v0", reward_type="dense").unwrapped
    env.reset(seed=5)
    root = env.get_state()
    sim = BatchedSim(env, 2, num_threads=2)
    twin = env.copy()
    expert_env = gym.make("stagegym/PushBall-v0", reward_type="dense").unwrapped
    obs, _ = expert_env.reset(seed=5)
    expert = expert_env.expert(seed=0)
    acts = np.zeros((30, 2, 5))
    for t in range(30):  # candidate 0 follows the expert (it completes stages), candidate 1 acts at random
        acts[t, 0] = expert.act(obs)
        obs, *_ = expert_env.step(acts[t, 0])
    acts[:, 1] = np.random.default_rng(2).uniform(-1, 1, (30, 5))
    sim.set_state(root)
    try:
        for i in range(2):
            twin.set_state(root)
            completed = []
            for t in range(30):
                expected = twin.simulate(acts[t, i])
                got = sim.simulate(acts[t, i : i + 1], np.array([i]), sync=False)
                assert (got[0][0], got[1][0], got[2][0]) == tuple(expected)
                assert (sim.envs[i].stage, sim.envs[i].potential) == (twin.stage, twin.potential)
                completed.append(expected[0])
            if i == 0:
                assert max(completed) >= 0  # the expert candidate passed a stage on the rows
            assert sim.envs[i].data.time < twin.data.time  # behind its row
            sim.sync(np.array([i]))
            np.testing.assert_array_equal(sim.envs[i].get_state(), twin.get_state())
    finally:
        sim.close()


def test_a_candidate_that_diverges_again_after_set_state_is_caught_each_time():
    """MuJoCo's reset of a diverged simulation leaves its warning count at 1; ``set_state`` clears the count, so a
    later divergence from the restored state counts again, in a single env and in the batched twins alike."""
    env = gym.make("stagegym/PushBall-v0").unwrapped
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(5))
    root = env.get_state()
    single = []
    for _ in range(3):
        env.set_state(root)
        env.data.qvel[:] = 1e30
        single.append(env.simulate(np.zeros(5))[1])
    sim = BatchedSim(env, 2, num_threads=2)
    try:
        batched = []
        for _ in range(3):
            sim.set_state(root)
            sim._shards.physics[0].batch.qvel[0] = 1e30
            batched.append(sim.simulate(np.zeros((2, 5)), sync=False)[1].tolist())
    finally:
        sim.close()
    assert single == [True, True, True]
    assert batched == [[True, False]] * 3


@pytest.mark.parametrize("env_id", ["stagegym/Tetris-v0", "stagegym/KitAssembly-v0"])
def test_twins_from_a_latched_root_track_the_last_stage_on_the_rows(env_id):
    """Tetris's and Kit Assembly's twins start from a state mid-way through the last stage, with the set-down latch
    set (the expert has just set the object down), and run on the batch's rows (``sync=False``): the expert's own
    continuation completes the task and random actions do not, stage and potential equal a single env's at every
    step, and after ``sync()`` the whole state (latch included) is the single env's."""
    env = gym.make(env_id, reward_type="dense").unwrapped
    obs, _ = env.reset(seed=3)
    expert = env.expert(seed=3)
    actions, root = [], None
    for _ in range(400):
        action = expert.act(obs)
        if root is not None:
            actions.append(action)
        obs, _, term, trunc, _ = env.step(action)
        if root is None and env._placed:
            root = env.get_state()
        if term or trunc:
            break
    assert root is not None and env.stage == env.task.num_stages and len(actions) >= 3
    steps = len(actions)
    acts = np.zeros((steps, 2, 5))
    acts[:, 0] = actions
    acts[:, 1] = np.random.default_rng(4).uniform(-1, 1, (steps, 5))
    sim = BatchedSim(env, 2, num_threads=2)
    twin = env.copy()
    try:
        assert sim._shards.fused and all(h.tracks for h in sim._shards.hooks)  # on the rows
        sim.set_state(root)
        for i in range(2):
            twin.set_state(root)
            assert twin._placed
            done = False
            for t in range(steps):
                if done:
                    break
                expected = twin.simulate(acts[t, i])
                got = sim.simulate(acts[t, i : i + 1], np.array([i]), sync=False)
                assert (got[0][0], got[1][0], got[2][0]) == tuple(expected)
                assert (sim.envs[i].stage, sim.envs[i].potential) == (twin.stage, twin.potential)
                done = bool(expected[2] or expected[1])
            assert (twin.stage == twin.task.num_stages) == (i == 0)
            sim.sync(np.array([i]))
            np.testing.assert_array_equal(sim.envs[i].get_state(), twin.get_state())
    finally:
        sim.close()
