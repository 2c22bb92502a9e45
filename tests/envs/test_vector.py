"""The batched vector env (stagegym.envs.vector): exact against single envs, Gymnasium's vector contract,
autoreset, seeds, divergence, threads."""

from __future__ import annotations

import math
import os
import threading

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from stagegym.envs.abb.push_ball import PushBallEnv
from stagegym.envs.vector import BatchedHooks, StageVectorEnv
from stagegym.sim.batched import OwnPhysics
from tests.conftest import ENV_IDS

ABB_IDS = ["stagegym/PushBall-v0", "stagegym/Tetris-v0", "stagegym/KitAssembly-v0"]


def make_pair(env_id: str, n: int, *, mode: AutoresetMode = AutoresetMode.NEXT_STEP, **kwargs):
    """The batched env and Gymnasium's SyncVectorEnv over ``gym.make`` envs, same kwargs."""
    batched = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs)
    steps = kwargs.pop("max_episode_steps", None)
    kwargs.pop("num_threads", None)
    ref = SyncVectorEnv([lambda: gym.make(env_id, max_episode_steps=steps, **kwargs) for _ in range(n)], autoreset_mode=mode)
    return batched, ref


def assert_same(a, b, what: str) -> None:
    assert data_equivalence(a, b, exact=True), f"{what} differ:\n{a}\n{b}"


def run_side_by_side(batched, ref, actions_for, steps: int, seed: int) -> dict[str, int]:
    """Step both with the same actions; every output must be identical. Returns event counts."""
    out_b, out_r = batched.reset(seed=seed), ref.reset(seed=seed)
    assert_same(out_b, out_r, "reset")
    counts = {"done": 0, "stages": 0}
    for t in range(steps):
        actions = actions_for(t, out_r[0])
        out_b, out_r = batched.step(actions), ref.step(actions)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), out_b, out_r):
            assert_same(x, y, f"step {t}: {name}")
        counts["done"] += int(np.sum(out_r[2] | out_r[3]))
        counts["stages"] += int(np.sum(out_r[4]["stage_completed"] >= 0))
    return counts


class Experts:
    """Scripted experts driving the reference envs (a new one after each reset), random actions for the rest."""

    def __init__(self, ref: SyncVectorEnv, expert_envs: list[int], seed: int) -> None:
        self.ref, self.ids, self.rng = ref, expert_envs, np.random.default_rng(seed)
        self.experts: dict[int, object] = {}
        self.episode = [-1] * ref.num_envs

    def __call__(self, t: int, obs: np.ndarray) -> np.ndarray:
        acts = self.rng.uniform(-1, 1, self.ref.action_space.shape).astype(np.float32)
        for i in self.ids:
            env = self.ref.envs[i].unwrapped
            if self.episode[i] != env.episode:
                self.episode[i] = env.episode
                self.experts[i] = env.expert(noise=0.1 * i, seed=i)
            acts[i] = self.experts[i].act(obs[i])
        return acts


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_gives_the_batched_env(env_id):
    venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
    try:
        assert isinstance(venv.unwrapped, StageVectorEnv)
        assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        single = gym.make(env_id)
        assert venv.single_observation_space == single.observation_space
        assert venv.single_action_space == single.action_space
        assert venv.unwrapped.max_episode_steps == single.spec.max_episode_steps
        obs, info = venv.reset(seed=0)
        assert obs in venv.observation_space
        assert set(info) >= {"stage", "stages_done", "stage_completed", "is_success", "potential", "sim_unstable", "_stage"}
    finally:
        venv.close()


def test_the_env_spec_stays_plain_data():
    spec = gym.spec("stagegym/PushBall-v0")
    assert isinstance(spec.vector_entry_point, str)
    assert gym.envs.registration.EnvSpec.from_json(spec.to_json()).vector_entry_point == spec.vector_entry_point


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_exact_against_single_envs_through_resets(env_id):
    # short episodes: several truncations and autoresets within the run
    # one shard of 4: the ABB family's array hooks (shards below 4 envs run the per-env ones)
    batched, ref = make_pair(env_id, 4, max_episode_steps=25, num_threads=1)
    try:
        rng = np.random.default_rng(1)
        counts = run_side_by_side(batched, ref, lambda t, obs: rng.uniform(-1, 1, batched.action_space.shape).astype(np.float32), 60, seed=5)
        assert counts["done"] >= 8
    finally:
        batched.close()
        ref.close()


@pytest.mark.parametrize(("n", "num_threads", "control"), [(9, 1, "joint"), (9, 2, "ee"), (9, 3, "ee"), (3, 2, "ee")])
def test_exact_in_every_stepping_mode(n, num_threads, control):
    # one batch on 1-3 MuJoCo threads; 9 envs run the ABB array hooks, 3 the per-env ones
    batched, ref = make_pair("stagegym/Tetris-v0", n, max_episode_steps=15, num_threads=num_threads, control=control)
    try:
        rng = np.random.default_rng(7)
        shape = batched.action_space.shape
        counts = run_side_by_side(batched, ref, lambda t, obs: rng.uniform(-1, 1, shape).astype(np.float32), 35, seed=1)
        assert batched.unwrapped.num_threads == num_threads
        assert counts["done"] >= n
    finally:
        batched.close()
        ref.close()


@pytest.mark.parametrize("env_id", ABB_IDS)
def test_exact_with_experts_completing_stages(env_id):
    # the experts complete stages and whole tasks (termination, then an autoreset) in env 0 and 1
    batched, ref = make_pair(env_id, 4, reward_type="dense", num_threads=1)
    try:
        counts = run_side_by_side(batched, ref, Experts(ref, [0, 1], seed=0), 240 if "Kit" not in env_id else 320, seed=11)
        assert counts["stages"] >= 4 and counts["done"] >= 1
    finally:
        batched.close()
        ref.close()


def test_exact_pixels_and_state_through_resets():
    batched, ref = make_pair("stagegym/PushBall-v0", 2, obs_mode="pixels+state", width=32, height=32, max_episode_steps=20)
    try:
        rng = np.random.default_rng(2)
        counts = run_side_by_side(batched, ref, lambda t, obs: rng.uniform(-1, 1, (2, 5)).astype(np.float32), 52, seed=3)
        assert counts["done"] >= 4
        obs, *_ = batched.step(np.zeros((2, 5), np.float32))
        assert obs["pixels"].shape == (2, 32, 32, 3) and obs["pixels"].std() > 5  # real frames, every env
    finally:
        batched.close()
        ref.close()


def test_exact_pixels_only_with_depth():
    # 3 envs on 2 render processes (groups of 2 and 1), depth frames too
    batched, ref = make_pair("stagegym/Tetris-v0", 3, obs_mode="pixels", depth=True, width=24, height=24, max_episode_steps=15, num_threads=2)
    try:
        assert batched.unwrapped.render_processes_alive == 2
        rng = np.random.default_rng(3)
        run_side_by_side(batched, ref, lambda t, obs: rng.uniform(-1, 1, (3, 5)).astype(np.float32), 33, seed=0)
    finally:
        batched.close()
        ref.close()


def test_render_pool_renders_the_state_rows_it_is_given_and_frees_its_memory():
    from multiprocessing import shared_memory

    from stagegym.envs.render_pool import RenderPool
    from stagegym.sim.state import get_physics_state

    env = PushBallEnv(obs_mode="pixels", width=16, height=16)
    frames = {"pixels": (env.observation_space.shape, env.observation_space.dtype)}
    pool = RenderPool(PushBallEnv, {"obs_mode": "pixels", "width": 16, "height": 16}, frames, 3, len(get_physics_state(env.model, env.data)), 2)
    try:
        expected = []
        for i, seed in enumerate((0, 1, 2)):
            env.reset(seed=seed)
            for _ in range(3 * i):
                env.step(np.array([1.0, 0.0, -1.0, 0.0, 1.0], np.float32))
            pool.states[i] = get_physics_state(env.model, env.data)
            expected.append(env._image_obs()["pixels"])
        pool.start([2, 0])  # any subset, in any order
        pool.wait()
        np.testing.assert_array_equal(pool.images["pixels"][2], expected[2])
        np.testing.assert_array_equal(pool.images["pixels"][0], expected[0])
        assert not np.array_equal(expected[0], expected[2])
        name = pool._shm.name
    finally:
        pool.close()
        env.close()
    assert pool.processes_alive == 0
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=name)
    with pytest.raises(RuntimeError, match="closed"):
        pool.start([0])


def test_a_render_worker_that_dies_gives_a_clear_error():
    from stagegym.envs.render_pool import RenderPool

    pool = RenderPool(PushBallEnv, {"obs_mode": "pixels", "width": 16, "height": 16}, {"pixels": ((16, 16, 3), np.uint8)}, 2, 200, 2)
    try:
        pool._procs[1].kill()
        pool._procs[1].wait()
        with pytest.raises(RuntimeError, match="render worker 1 has exited|render worker exited"):
            pool.start([0, 1])
            pool.wait()
    finally:
        pool.close()
    assert pool.processes_alive == 0


def test_a_render_worker_that_cannot_start_says_why():
    from stagegym.envs.render_pool import RenderPool

    with pytest.raises(RuntimeError, match="failed to start(.|\n)*no_such_option"):
        RenderPool(PushBallEnv, {"obs_mode": "pixels", "no_such_option": 1}, {"pixels": ((8, 8, 3), np.uint8)}, 1, 10, 1)


def test_same_step_autoreset_matches_sync_vector_env():
    batched, ref = make_pair("stagegym/PushBall-v0", 3, mode=AutoresetMode.SAME_STEP, max_episode_steps=18)
    try:
        assert batched.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        rng = np.random.default_rng(4)
        counts = run_side_by_side(batched, ref, lambda t, obs: rng.uniform(-1, 1, (3, 5)).astype(np.float32), 55, seed=8)
        assert counts["done"] >= 6
    finally:
        batched.close()
        ref.close()


class GenericPushBall(PushBallEnv):
    """Push a Ball without the ABB family's batched hooks: the per-env fallback every family gets."""

    @classmethod
    def _batched_hooks(cls):
        return None


def test_generic_fallback_is_exact_for_a_family_without_batched_hooks():
    batched = StageVectorEnv(GenericPushBall, 2, max_episode_steps=20)
    ref = SyncVectorEnv([lambda: gym.wrappers.TimeLimit(GenericPushBall(), 20) for _ in range(2)])
    try:
        assert all(type(h) is BatchedHooks for h in batched._hooks)
        rng = np.random.default_rng(5)
        counts = run_side_by_side(batched, ref, lambda t, obs: rng.uniform(-1, 1, (2, 5)).astype(np.float32), 50, seed=2)
        assert counts["done"] >= 4
    finally:
        batched.close()
        ref.close()


class SubstepPushBall(PushBallEnv):
    """Steps its own physics, with Python between substeps (what the wheel-loader's soil model does): here
    a small side force on the ball that changes every 5 substeps."""

    def _simulate(self) -> None:
        m, d = self.model, self.data
        self._tick += 1
        mujoco.mj_step2(m, d)
        for k in range(1, self.frame_skip):
            if k % 5 == 0:
                d.xfrc_applied[self._ball, 0] = 0.02 * math.sin(40.0 * d.time)
            mujoco.mj_step(m, d)
        mujoco.mj_step1(m, d)


@pytest.mark.parametrize("obs_mode", ["state", "pixels+state"])
def test_a_family_stepping_its_own_physics_stays_exact(obs_mode):
    kwargs = {"obs_mode": obs_mode, "width": 16, "height": 16}
    batched = StageVectorEnv(SubstepPushBall, 2, max_episode_steps=20, **kwargs)
    ref = SyncVectorEnv([lambda: gym.wrappers.TimeLimit(SubstepPushBall(**kwargs), 20) for _ in range(2)])
    try:
        assert all(type(p) is OwnPhysics for p in batched._shards)
        rng = np.random.default_rng(6)
        counts = run_side_by_side(batched, ref, lambda t, obs: rng.uniform(-1, 1, (2, 5)).astype(np.float32), 45, seed=9)
        assert counts["done"] >= 4
    finally:
        batched.close()
        ref.close()


def test_seeds_reset_mask_and_determinism():
    venv = gym.make_vec("stagegym/Tetris-v0", num_envs=3, vectorization_mode="vector_entry_point")
    twin = gym.make_vec("stagegym/Tetris-v0", num_envs=3, vectorization_mode="vector_entry_point")
    try:
        obs, _ = venv.reset(seed=7)
        single = gym.make("stagegym/Tetris-v0")
        for i in range(3):  # env i is seeded with seed + i, as in SyncVectorEnv
            np.testing.assert_array_equal(obs[i], single.reset(seed=7 + i)[0])
        assert not np.array_equal(obs[0], obs[1])
        obs_list, _ = twin.reset(seed=[7, 8, 9])
        np.testing.assert_array_equal(obs, obs_list)
        actions = np.random.default_rng(0).uniform(-1, 1, (10, 3, 5)).astype(np.float32)
        for a in actions:
            assert_same(venv.step(a), twin.step(a), "twin rollouts")
        mask = np.array([False, True, False])
        venv.step(actions[0])
        obs, info = venv.reset(seed=[None, 8, None], options={"reset_mask": mask})
        np.testing.assert_array_equal(obs[1], single.reset(seed=8)[0])
        np.testing.assert_array_equal(info["_stage"], mask)
        with pytest.raises(ValueError, match="reset_mask"):
            venv.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
        with pytest.raises(ValueError, match="one seed per env"):
            venv.reset(seed=[1, 2])
    finally:
        venv.close()
        twin.close()


def check_vector_env(venv: gym.vector.VectorEnv, steps: int = 30) -> None:
    """The checks Gymnasium's vector envs meet (spaces, dtypes, info masks, autoreset) on any vector env."""
    n = venv.num_envs
    assert isinstance(venv.metadata.get("autoreset_mode"), AutoresetMode)
    assert venv.observation_space == gym.vector.utils.batch_space(venv.single_observation_space, n)
    assert venv.action_space == gym.vector.utils.batch_space(venv.single_action_space, n)
    obs, info = venv.reset(seed=0)
    assert obs in venv.observation_space
    venv.action_space.seed(0)
    done = np.zeros(n, dtype=bool)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
        assert obs in venv.observation_space
        assert reward.shape == (n,) and reward.dtype == np.float64
        assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_ and terminated.shape == (n,)
        for key, value in info.items():
            if not key.startswith("_") and key not in ("final_obs", "final_info"):
                assert len(value) == n and info[f"_{key}"].dtype == np.bool_, key
        # NEXT_STEP: an env that ended is reset on the following step, with reward 0
        assert np.all(reward[done] == 0) and not np.any((terminated | truncated)[done])
        done = terminated | truncated


def test_gymnasium_vector_env_checks():
    venv = gym.make_vec("stagegym/KitAssembly-v0", num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=9)
    try:
        check_vector_env(venv)
        # the same checks hold for Gymnasium's own vector env: the checker is fair
        ref = gym.make_vec("stagegym/KitAssembly-v0", num_envs=2, vectorization_mode="sync", max_episode_steps=9)
        check_vector_env(ref)
        ref.close()
    finally:
        venv.close()


def test_step_before_reset_and_bad_actions_are_refused():
    venv = gym.make_vec("stagegym/PushBall-v0", num_envs=2, vectorization_mode="vector_entry_point")
    try:
        with pytest.raises(RuntimeError, match="reset"):
            venv.step(np.zeros((2, 5), np.float32))
        venv.reset(seed=0)
        with pytest.raises(ValueError, match="shape"):
            venv.step(np.zeros(5, np.float32))
        bad = np.zeros((2, 5), np.float32)
        bad[1, 2] = np.nan
        with pytest.raises(ValueError, match=r"envs \[1\].*NaN"):
            venv.step(bad)
        with pytest.raises(ValueError, match="dtype"):
            venv.step(np.full((2, 5), "a"))
        obs, *_ = venv.step(np.full((2, 5), 7.0))  # out of range: clipped, as in the single env
        assert np.isfinite(obs).all()
    finally:
        venv.close()


def test_a_diverging_env_truncates_alone():
    batched, ref = make_pair("stagegym/PushBall-v0", 3)
    try:
        batched.reset(seed=0)
        ref.reset(seed=0)
        zero = np.zeros((3, 5), np.float32)
        batched.step(zero)
        ref.step(zero)
        # blow up env 1's physics in its shard (what a NaN from a bad contact would do)
        venv = batched.unwrapped
        k = venv._shard_of(1)
        j = 1 - venv._slices[k].start
        venv._shards[k].batch.qvel[j] = 1e30
        venv.envs[1].data.qvel[:] = 1e30  # where the per-env hooks copy the physics from
        obs, reward, terminated, truncated, info = batched.step(zero)
        assert truncated.tolist() == [False, True, False] and info["sim_unstable"].tolist() == [False, True, False]
        assert np.isfinite(obs).all() and obs in batched.observation_space
        ref_out = ref.step(zero)
        for i in (0, 2):  # the others carry on exactly as single envs
            np.testing.assert_array_equal(obs[i], ref_out[0][i])
        obs, reward, terminated, truncated, info = batched.step(zero)  # env 1 is reset (NEXT_STEP)
        assert reward[1] == 0.0 and not truncated[1] and info["stage"][1] == 0 and np.isfinite(obs).all()
    finally:
        batched.close()
        ref.close()


def test_a_divergence_in_an_episodes_first_step_truncates_too():
    """A divergence in the very first substep of an episode: the row tracking reads the batch's warning counters,
    so the env truncates as a single env does."""
    batched, ref = make_pair("stagegym/PushBall-v0", 3)
    try:
        batched.reset(seed=1)
        ref.reset(seed=1)
        venv = batched.unwrapped
        assert venv._row_tracking
        venv._shards[0].batch.qvel[2] = 1e30  # env 2 diverges in the very first substep
        ref.envs[2].unwrapped.data.qvel[:] = 1e30
        zero = np.zeros((3, 5), np.float32)
        out_b, out_r = batched.step(zero), ref.step(zero)
        assert out_b[3].tolist() == out_r[3].tolist() == [False, False, True]
        assert out_b[4]["sim_unstable"].tolist() == [False, False, True]
        for i in (0, 1):
            np.testing.assert_array_equal(out_b[0][i], out_r[0][i])
    finally:
        batched.close()
        ref.close()


@pytest.mark.parametrize(
    ("env_id", "reading"), [("stagegym/PushBall-v0", "ball_pos"), ("stagegym/Tetris-v0", "block_pos"), ("stagegym/KitAssembly-v0", "nut_pos")]
)
def test_row_tracked_tasks_step_on_the_rows_and_bring_the_envs_up_to_date_when_read(env_id, reading):
    """The ABB tasks' hooks track the stages of all their envs on the batch's rows: a step copies no env's MjData
    back out, and reading the envs (``envs``, ``call``, ``render``) first copies the ones behind."""
    batched, ref = make_pair(env_id, 3)
    venv = batched.unwrapped
    try:
        assert venv._row_tracking
        batched.reset(seed=4)
        ref.reset(seed=4)
        shard = venv._shards[0]
        assert not shard.stale.any()  # a reset leaves each env's MjData current
        acts = np.random.default_rng(3).uniform(-1, 1, (15, 3, 5)).astype(np.float32)
        for a in acts:
            out_b, out_r = batched.step(a), ref.step(a)
            assert_same(out_b, out_r, "step")
        assert shard.stale.tolist() == [True, True, True]  # stepped on the rows alone
        positions = venv.call(reading)
        assert not shard.stale.any()
        for i in range(3):
            np.testing.assert_array_equal(positions[i], getattr(ref.envs[i].unwrapped, reading)())
            for field in ("qpos", "qvel", "xpos", "site_xpos", "qacc_warmstart", "sensordata"):
                np.testing.assert_array_equal(getattr(venv._envs[i].data, field), getattr(ref.envs[i].unwrapped.data, field), err_msg=field)
        batched.step(acts[0])
        assert shard.stale.all() and venv.envs[1].data.time == ref.envs[1].unwrapped.data.time + 0.05 and not shard.stale.any()
    finally:
        batched.close()
        ref.close()


@pytest.mark.parametrize("env_id", ABB_IDS)
def test_a_subclass_with_hooks_of_its_own_is_stepped_with_them(env_id):
    """A subclass of an ABB task with its own task observation terms, stage check and shaping is not tracked on the
    batch's rows: the batched env runs its own hooks on copied envs and gives what single envs give (observations,
    rewards, stages), not what the task's kernels would."""
    base = gym.envs.registration.load_env_creator(gym.spec(env_id).entry_point)

    class Own(base):
        def _task_obs_into(self, out: np.ndarray) -> None:
            out[:] = 0.25

        def _stage_predicate(self, stage: int) -> bool:
            return stage == 0 and self.elapsed_steps >= 3

        def _stage_progress(self, stage: int) -> float:
            return 0.5 * stage + 0.01 * self.elapsed_steps

    assert not base._batched_hooks()([Own() for _ in range(2)]).tracks
    venv = StageVectorEnv(Own, 4, max_episode_steps=50, num_threads=2, reward_type="dense")
    singles = [Own(reward_type="dense") for _ in range(4)]
    try:
        assert not venv._row_tracking
        obs_b, _ = venv.reset(seed=8)
        obs_r = np.stack([e.reset(seed=8 + i)[0] for i, e in enumerate(singles)])
        np.testing.assert_array_equal(obs_b, obs_r)
        rng = np.random.default_rng(0)
        for _ in range(6):
            acts = rng.uniform(-1, 1, (4, 5)).astype(np.float32)
            obs_b, rew_b, _, _, info_b = venv.step(acts)
            outs = [e.step(a) for e, a in zip(singles, acts)]
            np.testing.assert_array_equal(obs_b, np.stack([o[0] for o in outs]))
            np.testing.assert_array_equal(rew_b, np.array([o[1] for o in outs]))
            assert info_b["stage"].tolist() == [o[4]["stage"] for o in outs]
        proprio = singles[0].proprio_dim
        assert (obs_b[:, proprio:] == 0.25).all() and (info_b["stage"] == 1).all()  # the subclass's own terms and check
        assert singles[0].potential == pytest.approx((1 + 0.5 + 0.01 * 6) / singles[0].task.num_stages)  # and shaping
    finally:
        venv.close()


def os_threads() -> int:
    """Threads of this process as the kernel counts them (MuJoCo's own pool included)."""
    return len(os.listdir("/proc/self/task"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads through /proc")
@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
def test_close_frees_the_threads(obs_mode):
    before, before_os = threading.active_count(), os_threads()
    venv = gym.make_vec("stagegym/PushBall-v0", num_envs=4, vectorization_mode="vector_entry_point", num_threads=3, obs_mode=obs_mode, width=16, height=16)
    inner = venv.unwrapped
    venv.reset(seed=0)
    venv.step(np.zeros((4, 5), np.float32))
    assert inner.num_threads == 3
    if obs_mode == "state":  # one batch on 3 MuJoCo threads, the caller being one: no Python thread
        assert inner.threads_alive == 0 and os_threads() == before_os + 2
    else:  # the same batch, the frames rendered by one worker process per thread
        assert inner.threads_alive == 0 and inner.render_processes_alive == 3
    venv.close()
    assert inner.threads_alive == 0 and inner.render_processes_alive == 0 and inner.closed
    assert threading.active_count() <= before
    if obs_mode == "state":
        assert os_threads() == before_os
    with pytest.raises(RuntimeError, match="closed"):
        inner.step(np.zeros((4, 5), np.float32))
    venv.close()  # twice is harmless


def test_render_gives_a_frame_per_env():
    venv = gym.make_vec("stagegym/PushBall-v0", num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array", render_width=32, render_height=32)
    try:
        venv.reset(seed=0)
        frames = venv.render()
        assert len(frames) == 2 and frames[0].shape == (32, 32, 3) and not np.array_equal(frames[0], frames[1])
    finally:
        venv.close()


def test_a_family_that_edits_its_model_while_running_steps_its_own_physics():
    """Cloth Fold's grasp edits its model mid-episode (``own_physics``): each env steps on its own model and data."""
    batched = gym.make_vec("stagegym/ClothFold-v0", num_envs=2, vectorization_mode="vector_entry_point")
    try:
        assert all(type(p) is OwnPhysics for p in batched.unwrapped._shards)
    finally:
        batched.close()
    pushball = gym.make_vec("stagegym/PushBall-v0", num_envs=2, vectorization_mode="vector_entry_point")
    try:
        assert not any(type(p) is OwnPhysics for p in pushball.unwrapped._shards)
    finally:
        pushball.close()
