"""The wheel-loader at the pile: real scooping, mass conservation, spills, seasons, exact state with particles."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from stagegym.envs.loader.pile_loading import FILL_VOLUME, PileLoadingEnv
from stagegym.envs.loader.seasons import SEASONS
from stagegym.envs.loader.soil import SINK

ENV_ID = "stagegym/PileLoading-v0"


def expert_until(env: PileLoadingEnv, seed: int, phase: str, mistake: str | None = None, max_steps: int = 400):
    """Reset with ``seed`` and drive the operator until it enters ``phase``; returns (operator, infos)."""
    obs, info = env.reset(seed=seed)
    op = env.expert(seed=seed, mistake=mistake)
    infos = [info]
    for _ in range(max_steps):
        if op.phase == phase:
            break
        obs, _, term, trunc, info = env.step(op.act(obs))
        infos.append(info)
        if term or trunc:
            break
    return op, infos


def test_fill_is_zero_with_an_empty_bucket_and_rises_when_the_expert_scoops():
    env = PileLoadingEnv()
    _, info = env.reset(seed=3)
    assert info["bucket_fill"] == 0.0 and info["spilled"] == 0.0
    assert not env.soil.active.any()  # the heap is all heightfield until the bucket cuts it
    op, infos = expert_until(env, 3, "hold")
    fills = np.array([i["bucket_fill"] for i in infos])
    assert fills[:10].max() == 0.0  # driving up moves no material
    assert fills.max() >= env.fill_target() > 0  # the scoop really fills the bucket (>= 0.1 m^3)
    assert infos[-1]["is_success"]
    # the fill is particles inside the bucket: each stands for its lattice cell of bulk material
    count = fills.max() / env.soil.particle_mass
    assert abs(count - round(count)) < 1e-9
    assert np.isclose(env.fill_target(), FILL_VOLUME * env.season.material.density)


@pytest.mark.parametrize("mistake", [None, "dump"])
def test_mass_is_conserved_between_heap_particles_and_bucket(mistake):
    env = PileLoadingEnv(season="autumn")
    obs, _ = env.reset(seed=1)
    total = env.soil.total_volume()
    heap = env.soil.heap_volume()
    assert np.isclose(total, heap)
    op = env.expert(seed=1, mistake=mistake)
    lowest_heap = heap
    for _ in range(250):
        obs, _, term, trunc, info = env.step(op.act(obs))
        assert abs(env.soil.total_volume() - total) < 1e-9 * total
        lowest_heap = min(lowest_heap, env.soil.heap_volume())
        if term or trunc:
            break
    assert heap - lowest_heap > FILL_VOLUME  # material really left the heightfield


def test_spilled_material_is_not_counted_in_the_bucket():
    env = PileLoadingEnv(season="winter")
    op, infos = expert_until(env, 2, "hold", mistake="dump")
    peak = max(i["bucket_fill"] for i in infos)
    last = infos[-1]
    assert peak >= env.fill_target()
    assert last["bucket_fill"] < 0.2 * peak  # tipped out ...
    assert last["spilled"] > 0.5 * peak  # ... and counted as spilled once it came to rest
    assert not last["stages_done"][2]


def test_full_episode_fill_is_measured_from_particle_positions():
    env = PileLoadingEnv()
    expert_until(env, 0, "hold")
    inside = env.soil.in_bucket()
    assert inside.sum() > 0
    # moving the bucket's particles far away empties the measured fill
    d = env.data
    for i in np.flatnonzero(inside):
        d.qpos[env.soil.qadr[i] : env.soil.qadr[i] + 3] = [20.0 + i, 20.0, 0.5]
    mujoco.mj_forward(env.model, d)
    assert env.bucket_fill() == 0.0


def test_heightfield_edits_reach_the_collision_model():
    env = PileLoadingEnv()
    env.reset(seed=4)
    soil = env.soil
    adr, n = int(env.model.hfield_adr[soil.hfield_id]), soil.grid.cells**2
    field = env.model.hfield_data[adr : adr + n].reshape(soil.heights.shape) * soil.grid.top - SINK
    visible = soil.heights >= SINK
    assert np.allclose(field[visible], soil.heights[visible], atol=1e-6)
    # a ray straight down onto the heap's top hits it at its height; after the heap is cut there, lower
    r, c = np.unravel_index(np.argmax(soil.heights), soil.heights.shape)
    gx, gy = soil.cell_xy()
    start = np.array([gx[r, c], gy[r, c], 5.0])
    geom = np.array([-1], dtype=np.int32)
    top = 5.0 - mujoco.mj_ray(env.model, env.data, start, np.array([0, 0, -1.0]), None, 1, -1, geom)
    assert abs(top - soil.heights[r, c]) < 0.02
    soil.heights[r - 2 : r + 3, c - 2 : c + 3] = 0.2
    soil._write_heights()
    mujoco.mj_forward(env.model, env.data)
    low = 5.0 - mujoco.mj_ray(env.model, env.data, start, np.array([0, 0, -1.0]), None, 1, -1, geom)
    assert abs(low - 0.2) < 0.02


def test_seasons_change_the_images_but_not_the_stage_logic():
    envs = {s: PileLoadingEnv(season=s, obs_mode="pixels", width=64, height=64) for s in SEASONS}
    summer = envs["summer"]
    op, _ = expert_until(summer, 5, "curl")  # mid-scoop: stages 0 and part of 1, particles in the bucket
    state = summer.get_state()
    images = {}
    for name, env in envs.items():
        if name != "summer":
            env.reset(seed=0)
            env.set_state(state)
        images[name] = env.observe().astype(np.float64)
        assert env.stage == summer.stage
        assert [env.stage_holds(k) for k in range(3)] == [summer.stage_holds(k) for k in range(3)]
        assert np.isclose(env.soil.total_volume(), summer.soil.total_volume())
    assert np.abs(images["summer"] - images["winter"]).mean() > 20
    assert np.abs(images["summer"] - images["autumn"]).mean() > 20
    # winter light is low: the winter view of the same scene, snow and all, is darker than the summer one
    assert images["winter"].mean() < images["summer"].mean() - 3


def test_seeded_episodes_with_the_particle_pool_are_bit_identical():
    a, b = PileLoadingEnv(), PileLoadingEnv()
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    pa, pb = a.expert(seed=7), b.expert(seed=7)
    active = 0
    for _ in range(90):
        oa, ra, ta, _, ia = a.step(pa.act(oa))
        ob, rb, tb, _, ib = b.step(pb.act(ob))
        assert np.array_equal(oa, ob) and ra == rb and ia["bucket_fill"] == ib["bucket_fill"]
        active = max(active, int(a.soil.active.sum()))
        if ta:
            break
    assert active > 20
    assert np.array_equal(a.get_state(), b.get_state())


def test_state_mid_scoop_continues_exactly_in_a_fresh_env():
    env = PileLoadingEnv()
    op, _ = expert_until(env, 6, "crowd")
    for _ in range(3):
        env.step(op.act(None))
    assert env.soil.active.sum() > 5
    state = env.get_state()
    other = PileLoadingEnv()
    other.reset(seed=123)
    other.set_state(state)
    assert np.array_equal(other.get_state(), state)
    for _ in range(15):  # the operator's own actions: scooping goes on, particles keep spawning
        act = op.act(None)
        o1, r1, t1, _, i1 = env.step(act)
        o2, r2, t2, _, i2 = other.step(act)
        assert np.array_equal(o1, o2) and r1 == r2 and i1["bucket_fill"] == i2["bucket_fill"]
        if t1:
            break
    assert np.array_equal(env.get_state(), other.get_state())


def test_reset_follows_the_paper_start_and_randomises_within_a_season():
    starts = []
    for seed in range(6):
        env = PileLoadingEnv()
        env.reset(seed=seed)
        lip = env.lip_pos()
        gap = float(np.hypot(*(lip[:2] - env.soil.centre))) - env._toe
        assert 0.8 <= gap <= 5.2  # 1-5 m from the pile's edge
        assert lip[2] < 0.1 and abs(env.bucket_pitch()) < 0.05 and env.joint("boom") < 0.05  # bucket level and low
        assert env.bucket_fill() == 0.0
        starts.append((gap, env.model.light_dir[env.model.light("sun").id].copy()))
    gaps = [g for g, _ in starts]
    assert np.std(gaps) > 0.3
    assert not np.allclose(starts[0][1], starts[1][1])  # the sun moves between episodes


def test_telescope_is_locked_by_default_and_can_be_unlocked():
    locked = gym.make(ENV_ID).unwrapped
    assert locked.action_space.shape == (4,)
    locked.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        locked.step(rng.uniform(-1, 1, 4).astype(np.float32))
    assert abs(locked.joint("telescope")) < 1e-3
    free = gym.make(ENV_ID, telescopic=True).unwrapped
    assert free.action_space.shape == (5,)
    free.reset(seed=0)
    for _ in range(20):
        free.step(np.array([0, 0, 0, 0, 1.0], dtype=np.float32))
    assert free.joint("telescope") > 0.3


def test_bad_season_names_the_choices():
    with pytest.raises(ValueError, match=r"season='spring' is not one of \('summer', 'autumn', 'winter'\)"):
        gym.make(ENV_ID, season="spring")


def test_both_mistakes_miss_their_stage_across_seasons():
    for season, mistake, stage in (("winter", "short", 1), ("autumn", "dump", 2)):
        env = gym.make(ENV_ID, season=season)
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            op = env.unwrapped.expert(seed=seed, mistake=mistake)
            for _ in range(400):
                obs, _, term, trunc, info = env.step(op.act(obs))
                if term or trunc:
                    break
            assert info["stage"] == stage, (season, mistake, seed, info["stage"])


def test_expert_through_gym_make_in_every_season():
    for season in SEASONS:
        env = gym.make(ENV_ID, season=season)
        wins = 0
        for seed in range(4):
            obs, _ = env.reset(seed=seed)
            op = env.unwrapped.expert(seed=seed)
            for _ in range(400):
                obs, _, term, trunc, info = env.step(op.act(obs))
                if term or trunc:
                    break
            wins += info["is_success"]
        assert wins >= 3, (season, wins)


def test_a_twin_of_an_env_never_reset_has_the_same_state_layout():
    """Planners copy the env they are handed, which may not have been reset yet."""
    env = PileLoadingEnv()
    twin = env.copy(render_mode=None)
    assert twin.get_state().shape == env.get_state().shape
