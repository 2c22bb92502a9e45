"""SB3's VecEnv over the batched vector env: the same as DummyVecEnv step for step, and usable by SB3 and the bench."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecEnv  # noqa: E402

from stagegym.baselines.sb3 import SB3Agent, batched_vec_env  # noqa: E402
from stagegym.baselines.vec import BatchedVecEnv  # noqa: E402
from stagegym.bench.execute import RunEnvFactory  # noqa: E402
from stagegym.contracts import Budget  # noqa: E402


def same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and bool(np.all(a == b))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("kwargs", [{"reward_type": "dense"}, {"obs_mode": "pixels+state", "width": 24, "height": 24}])
def test_matches_dummy_vec_env_step_for_step(kwargs):
    n, limit = 3, 20
    batched = BatchedVecEnv("stagegym/PushBall-v0", n, env_kwargs={**kwargs, "max_episode_steps": limit})
    dummy = DummyVecEnv([lambda: gym.make("stagegym/PushBall-v0", max_episode_steps=limit, **kwargs) for _ in range(n)])
    try:
        assert isinstance(batched, VecEnv)
        assert batched.observation_space == dummy.observation_space and batched.action_space == dummy.action_space
        batched.seed(4)
        dummy.seed(4)
        assert same(batched.reset(), dummy.reset())
        assert all(same(a, b) for a, b in zip(batched.reset_infos, dummy.reset_infos))
        rng = np.random.default_rng(0)
        ends = 0
        for t in range(55):
            actions = rng.uniform(-1, 1, (n, 5)).astype(np.float32)
            ob, rb, db, ib = batched.step(actions)
            od, rd, dd, id_ = dummy.step(actions)
            assert same(ob, od) and same(rb, rd) and same(db, dd), t
            for a, b in zip(ib, id_):
                assert same(a, b), (t, a, b)
            ends += int(db.sum())
        assert ends >= 6
        assert all(same(a, b) for a, b in zip(batched.reset_infos, dummy.reset_infos))
        assert batched.get_attr("frame_skip") == dummy.get_attr("frame_skip")
        assert batched.env_is_wrapped(gym.Wrapper) == [False] * n
    finally:
        batched.close()
        dummy.close()


def test_ppo_trains_on_it_and_nan_checks_pass():
    venv = VecCheckNan(BatchedVecEnv("stagegym/PushBall-v0", 2, env_kwargs={"reward_type": "dense"}), raise_exception=True)
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    assert model.num_timesteps == 128
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (2, 5)
    venv.close()


def test_sb3_agent_vec_env_batched_with_the_bench_factory():
    agent = SB3Agent("ppo", n_envs=2, vec_env="batched", algo_kwargs={"n_steps": 64, "n_epochs": 1})
    agent.learn(RunEnvFactory("stagegym/PushBall-v0", "dense"), budget=Budget(env_steps=128, wall_time_s=120), seed=0)
    assert agent.stats["train_steps"] >= 128
    with pytest.raises(ValueError, match="learned reward 'stage-terminal'"):
        batched_vec_env(RunEnvFactory("stagegym/PushBall-v0", "stage-terminal"), 2)
    with pytest.raises(ValueError, match="bench's env factory"):
        batched_vec_env(lambda: gym.make("stagegym/PushBall-v0"), 2)
    with pytest.raises(ValueError, match="vec_env must be one of"):
        SB3Agent("ppo", vec_env="threads")


def test_bench_vec_flag_reaches_sb3_agents_only():
    from stagegym.bench.config import expand, make_config

    cfg = make_config(None, agent=["ppo", "random"], reward=["dense", "stage-terminal"], vec="batched", n_envs=4)
    kw = {(s.agent, s.reward): s.agent_kwargs for s in expand(cfg)}
    assert kw[("ppo", "dense")]["vec_env"] == "batched" and kw[("ppo", "dense")]["n_envs"] == 4
    assert "vec_env" not in kw[("ppo", "stage-terminal")]  # a learned reward keeps the agent's own vector env
    assert "vec_env" not in kw[("random", "dense")]
    with pytest.raises(ValueError, match="vec"):
        make_config(None, vec="threads")
