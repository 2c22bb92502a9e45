"""The BODA latent variable model and the latent-space CEM agent (baselines/planning/latent.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from stagegym.contracts import Budget
from stagegym.data import record_rollouts
from stagegym.baselines.planning import CEMConfig, StageLoopConfig
from stagegym.baselines.planning.latent import LatentAgentConfig, LatentCEMAgent
from stagegym.baselines.planning.latent_model import LatentModel, LatentModelConfig, pixel_env, stage_instructions, train_model

ENV_ID = "stagegym/PushBall-v0"
TINY = LatentModelConfig(action_dim=5, latent_dim=8, channels=(8, 16, 16, 32), hidden=64)


@pytest.fixture(scope="module")
def episodes():
    """One expert demonstration and one random episode of a 64x64 pixel twin, as the agent records them."""
    env = gym.make(ENV_ID)
    data = record_rollouts(lambda: pixel_env(env), ["expert", "random"], seed=0, noise=0.1, successful_only=False, max_steps=60)
    env.close()
    return data


@pytest.fixture(scope="module")
def trained(episodes):
    torch.manual_seed(0)
    model = LatentModel(TINY)
    losses = train_model(model, episodes, steps=40, batch_size=4, seq_len=4, lr=2e-3, seed=0)
    return model, losses


def test_collected_episodes_and_instruction_images(episodes):
    demo, rand = episodes
    assert demo.is_expert and rand.kind == "random"
    assert demo.pixels.shape == (len(demo.actions) + 1, 64, 64, 3) and demo.pixels.dtype == np.uint8
    assert demo.depth is None and demo.state is None  # a pixel twin observes frames only
    assert rand.actions.shape == (60, 5)
    assert (demo.stage_ends > 0).all()  # the expert completes every stage
    images, stages = stage_instructions(episodes)
    assert stages.tolist() == [0, 1, 2]
    assert np.array_equal(images[2], demo.pixels[-1])  # the last stage ends the episode


def test_elbo_increases_during_training(trained):
    _, losses = trained
    assert len(losses) == 40 and np.isfinite(losses).all()
    first, last = float(np.mean(losses[:5])), float(np.mean(losses[-5:]))
    # the loss is the negative ELBO per frame; it must fall clearly, not by noise
    assert last < first - 0.3 * abs(first), (first, last)


def test_elbo_terms(episodes):
    model = LatentModel(TINY)
    ep = episodes[0]
    x = torch.as_tensor(ep.pixels[:5]).permute(0, 3, 1, 2).float().div(255)[None]
    with torch.no_grad():
        elbo, terms = model.elbo(x, torch.as_tensor(ep.actions[:4])[None])
    assert elbo.shape == () and torch.isfinite(elbo)
    assert terms["kl_init"] >= 0 and terms["kl_dyn"] >= 0  # KL divergences
    assert float(elbo) == pytest.approx(5 * terms["log_lik"] - terms["kl_init"] - 4 * terms["kl_dyn"], rel=1e-4, abs=1.0)


def test_shapes(trained, episodes):
    model, _ = trained
    frames = episodes[0].pixels[:7]
    mu, std = model.encode(frames)
    assert mu.shape == std.shape == (7, 8) and (std > 0).all()
    one, _ = model.encode(frames[0])
    assert one.shape == (1, 8) and np.allclose(one[0], mu[0], atol=1e-6)
    latents = model.predict(torch.as_tensor(mu[:3]), torch.zeros(3, 4, 5))
    assert latents.shape == (3, 4, 8)
    with torch.no_grad():
        images = model.decode(torch.as_tensor(mu))
    assert images.shape == (7, 3, 64, 64) and 0.0 <= float(images.min()) and float(images.max()) <= 1.0
    with pytest.raises(ValueError, match="64x64"):
        model.encode(np.zeros((2, 32, 32, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        model.encode(np.zeros((2, 64, 64, 3), dtype=np.float32))


def test_save_load_round_trip_gives_identical_outputs(trained, episodes, tmp_path):
    model, _ = trained
    path = tmp_path / "model.pt"
    extra = torch.arange(6).reshape(2, 3)
    model.save(path, extras={"thing": extra})
    loaded, extras = LatentModel.load(path)
    assert loaded.config == model.config and torch.equal(extras["thing"], extra)
    frames = episodes[1].pixels[:9]
    for a, b in zip(model.encode(frames), loaded.encode(frames)):
        assert np.array_equal(a, b)
    s = torch.as_tensor(model.encode(frames)[0])
    acts = torch.as_tensor(episodes[1].actions[:9])[:, None].repeat(1, 3, 1)
    assert torch.equal(model.predict(s, acts), loaded.predict(s, acts))
    with torch.no_grad():
        assert torch.equal(model.decode(s), loaded.decode(s))
    # the file is plain tensors and numbers: torch's weights-only unpickler reads it
    assert torch.load(path, weights_only=True)["format"] == "stagegym-latent-model"


def test_damaged_or_foreign_files_raise_a_clear_error(trained, tmp_path):
    model, _ = trained
    path = tmp_path / "model.pt"
    model.save(path)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable stagegym latent model file"):
        LatentModel.load(truncated)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError, match="not a readable stagegym latent model file"):
        LatentModel.load(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ValueError, match="not a stagegym latent model file"):
        LatentModel.load(foreign)
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["dynamics.0.weight"] = torch.zeros(2, 2)
    damaged = tmp_path / "damaged.pt"
    torch.save(payload, damaged)
    with pytest.raises(ValueError, match="damaged stagegym latent model file"):
        LatentModel.load(damaged)
    with pytest.raises(FileNotFoundError):
        LatentModel.load(tmp_path / "missing.pt")


@pytest.mark.parametrize(
    ("config", "match"),
    [
        (LatentModelConfig(image_size=60), "divisible"),
        (LatentModelConfig(channels=()), "channels"),
        (LatentModelConfig(obs_std=0.0), "obs_std"),
    ],
)
def test_bad_model_config(config, match):
    with pytest.raises(ValueError, match=match):
        LatentModel(config)


def test_bad_agent_config():
    with pytest.raises(ValueError, match="seq_len"):
        LatentCEMAgent(LatentAgentConfig(seq_len=1))
    with pytest.raises(ValueError, match="demos"):
        LatentCEMAgent(LatentAgentConfig(demos=0))


def _agent_config() -> LatentAgentConfig:
    return LatentAgentConfig(
        model=TINY,
        demos=1,
        random_episodes=1,
        max_episode_steps=60,
        train_steps=15,
        batch_size=4,
        seq_len=4,
        planner=CEMConfig(
            population=64, elites=8, iterations=2, horizon=6, replan_every=2, stagewise=True,
            stage_loop=StageLoopConfig(alpha=0.8, patience=3),
        ),
    )


def _actions(policy, env, seed: int, n: int) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    policy.reset()
    out = []
    for _ in range(n):
        a = policy(obs)
        assert env.action_space.contains(a)
        out.append(a)
        obs, *_ = env.step(a)
    return np.array(out)


def test_agent_learns_plans_and_reloads(tmp_path):
    agent = LatentCEMAgent(_agent_config())
    assert agent.name == "cem-latent"
    agent.learn(lambda: gym.make(ENV_ID), budget=Budget(env_steps=400, wall_time_s=60), seed=3, log_dir=tmp_path)
    assert agent.stats["gradient_steps"] == 15 and agent.stats["train_steps"] <= 400
    assert agent.goals.shape == (3, 8) and (agent.scales > 0).all()
    # the policy acts on a state env (it renders the camera itself) and on a pixel env alike
    env = gym.make(ENV_ID)
    first = _actions(agent.policy(env), env, seed=1, n=4)
    again = _actions(agent.policy(env), env, seed=1, n=4)
    assert np.array_equal(first, again), "not deterministic for a seed"
    pixel = gym.make(ENV_ID, obs_mode="pixels")
    assert np.array_equal(_actions(agent.policy(pixel), pixel, seed=1, n=4), first)
    # the stage loop ran on the latent classifier
    policy = agent.policy(env)
    _actions(policy, env, seed=1, n=4)
    assert policy.stage_loop is not None and len(policy.stage_loop.history) == 2
    # learn() saved the agent; a loaded copy plans the same actions
    reloaded = LatentCEMAgent(_agent_config()).load(tmp_path / "latent_model.pt")
    assert np.allclose(reloaded.goals, agent.goals) and np.array_equal(reloaded.scales, agent.scales)
    assert np.array_equal(_actions(reloaded.policy(env), env, seed=1, n=4), first)
