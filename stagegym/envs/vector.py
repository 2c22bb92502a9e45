"""StageVectorEnv: N envs of one task in one process, their physics on MuJoCo's threads.

``gym.make_vec("stagegym/PushBall-v0", num_envs=8, vectorization_mode="vector_entry_point")`` builds one
(every stagegym id registers it as its ``vector_entry_point``). Why not Gymnasium's ``AsyncVectorEnv``:
one control step of an ABB task is ~0.3 ms, and the pipe round trip plus pickling per step eats a core;
on 2 cores ``AsyncVectorEnv`` is slower than one env. Here the N envs live in one process. With state
observations their physics is one persistent ``mujoco.batch.Batch`` (one ``MjData`` per env) that steps
all N on ``num_threads`` of MuJoCo's own threads in one call that holds no GIL, while the controller,
stage checks and observations run on the calling thread, array operations where a family provides them
(see ``stagegym.envs.batched_sim.Shards`` for why not Python worker threads). Pixel envs, and families
that step their own physics in Python, are split in ``num_threads`` shards, each with a thread of its
own for its Python, physics and rendering (GL contexts stay on the thread that made them). Why
``mujoco.batch`` rather than ``mujoco.rollout``: a rollout returns only ``mjSTATE_FULLPHYSICS`` rows, so
the solver's warm start would be lost between control steps and the envs would drift from single envs;
a persistent batch saves the whole ``mjSTATE_INTEGRATION`` row.

Exactness: env i of a StageVectorEnv gives bit for bit what ``gym.make(id)`` gives with the same seeds
and actions (observations, rewards, terminated/truncated, infos, through resets; tests check it). The
per-env Python is the env class's own code (``_apply_action``, ``_track_step``, ``_get_obs``, ``reset``)
run on an env that holds exactly the single env's ``MjData`` (with row tracking, below, from the moment it
is read); a family may add vectorised hooks
(:class:`BatchedHooks`, returned by its ``_batched_hooks``) for the controller and the state observation,
which must give the same bits (the ABB family's do), and for the stage tracking on the batch's rows
(``BatchedHooks.tracks``: the three ABB tasks'): then a step copies no env's ``MjData`` back out of the batch, and
reading the envs (``envs``, ``call``, ``get_attr``, ``set_attr``, ``render``) first copies out those behind.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, create_empty_array

from stagegym.envs.base import StageEnv, env_reward
from stagegym.envs.batched_sim import Shards
from stagegym.envs.render_pool import RenderPool
from stagegym.sim.batched import PhysicsShard
from stagegym.sim.kernels import clip_actions


#: the info keys every StageEnv reports (kept as arrays; a task's further keys go through ``_add_info``)
_GROUND_TRUTH = frozenset({"stage", "stages_done", "stage_completed", "is_success", "potential", "sim_unstable"})


class BatchedHooks:
    """A family's per-shard hooks over several envs at once; this base runs each env's own hooks.

    A subclass overrides :meth:`apply_actions` and :meth:`state_obs` with array operations over the
    shard's envs (and :meth:`push` if it writes the controls into the shard's rows itself) and must
    reproduce the per-env hooks bit for bit. ``envs`` are the shard's envs, whose ``data`` holds the
    current physics of each (copied out after every step, or, when :attr:`tracks`, only when read: then the
    hooks read the rows alone); ``shard.batch`` binds the rows as arrays.
    """

    #: whether :meth:`track` tracks the stages of all the shard's envs on the batch's rows (then the stepped
    #: envs' ``MjData`` are not copied out after each step, see ``PhysicsShard.mark_stale``)
    tracks = False

    def __init__(self, envs: Sequence[StageEnv]) -> None:
        self.envs = list(envs)
        self.shard: PhysicsShard | None = None

    def bind(self, shard: PhysicsShard) -> None:
        """The shard whose physics rows these envs are (called once, before the first reset)."""
        self.shard = shard

    def push(self, ids: np.ndarray) -> None:
        """Copy what :meth:`apply_actions` wrote into each env's ``data`` into the shard's rows."""
        shard, envs = self.shard, self.envs
        for j in ids.tolist():
            shard.push(j, envs[j].data)

    def apply_actions(self, ids: np.ndarray, actions: np.ndarray) -> None:
        """Turn validated, clipped float64 actions (one row per env of ``ids``) into controls."""
        envs = self.envs
        for j, action in zip(ids.tolist(), actions):
            envs[j]._apply_action(action)

    def state_obs(self, ids: np.ndarray, out: np.ndarray) -> None:
        """Write the float32 state observation of the envs ``ids`` into the rows of ``out``."""
        envs = self.envs
        for row, j in enumerate(ids.tolist()):
            out[row] = envs[j]._state_obs()

    def track(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What ``StageEnv._track_step`` does after a step (step count, divergence check, stage tracking,
        potential), for the envs ``ids``; returns the stage completed (-1 if none) and whether the physics
        diverged, per env of ``ids``. Here :meth:`track_each`; a subclass with :attr:`tracks` does it for all of
        them at once on the shard's rows, which leaves their ``MjData`` behind, and must give the same bits."""
        return self.track_each(ids)

    def track_each(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`track` by each env's own ``_track_step``, on its ``MjData`` copied out of the shard."""
        shard, envs = self.shard, self.envs
        completed = np.empty(len(ids), dtype=np.int64)
        unstable = np.empty(len(ids), dtype=np.bool_)
        for r, j in enumerate(ids.tolist()):
            env = envs[j]
            shard.fetch(j, env.data)
            env._tick += 1
            completed[r], unstable[r] = env._track_step()
        return completed, unstable

    def after_reset(self, j: int) -> None:
        """Env ``j`` was just reset (a subclass refreshes what it keeps per env)."""

    def close(self) -> None:
        """Drop the references to the shard (a subclass also drops the arrays it bound from its batch, which
        keep the batch and its threads alive)."""
        self.shard = None


class StageVectorEnv(VectorEnv):
    """``num_envs`` copies of a stagegym task, stepped together.

    Arguments: ``env_class`` (a :class:`StageEnv` subclass) or the id it is registered under, ``num_envs``,
    ``max_episode_steps`` (default: the task's, as ``gym.make`` applies it), ``autoreset_mode``
    (``AutoresetMode.NEXT_STEP``, the Gymnasium default, or ``SAME_STEP``: the final observation and info
    in ``info["final_obs"]`` / ``info["final_info"]``), ``num_threads`` (physics threads; default: the
    CPU count, at most ``num_envs``) and the env's own kwargs (``obs_mode``, ``width``, ``reward_type``, ...).

    ``reset(seed=s)`` seeds env i with ``s + i`` (or a list, one per env), as ``SyncVectorEnv`` does;
    ``options={"reset_mask": mask}`` resets only some. ``info`` holds the single env's ground-truth keys
    as arrays with their ``_key`` masks. A diverging env truncates alone (``info["sim_unstable"]``).
    ``close()`` stops the threads and frees the GL contexts.
    """

    def __init__(
        self,
        env_class: type[StageEnv] | str,
        num_envs: int,
        *,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        num_threads: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        if isinstance(env_class, str):
            env_class = _class_of(env_class)
        if not (isinstance(env_class, type) and issubclass(env_class, StageEnv)):
            raise TypeError(f"StageVectorEnv needs a StageEnv subclass or its id; got {env_class!r}.")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer; got {num_envs!r}.")
        mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AutoresetMode(autoreset_mode)
        if mode == AutoresetMode.DISABLED:
            raise ValueError("autoreset_mode=DISABLED is not supported; use NEXT_STEP (default) or SAME_STEP.")
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self._envs: list[StageEnv] = [env_class(**env_kwargs) for _ in range(self.num_envs)]
        first = self._envs[0]
        self.task = first.task
        self.max_episode_steps = int(max_episode_steps if max_episode_steps is not None else first.task.max_episode_steps)
        self.render_mode = first.render_mode
        self.metadata = {**first.metadata, "autoreset_mode": mode}
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.frame_skip = first.frame_skip

        # a family on MuJoCo's own stepping: fused (Python here, the physics of all envs in one call on
        # MuJoCo's threads), pixel frames rendered by one worker process per thread (RenderPool); a family
        # that steps its own physics: each shard on its own thread, rendering included (see Shards)
        pixels = first.obs_mode != "state"
        sh = Shards.build(self._envs, num_threads)
        self._sh = sh
        self._slices, self._shards, self._hooks = sh.slices, sh.physics, sh.hooks
        self.num_threads = sh.threads
        self._render: RenderPool | None = None
        if pixels and sh.fused and sh.threads > 1:
            space = self.single_observation_space
            frames = {k: (space[k].shape, space[k].dtype) for k in ("pixels", "depth") if k in space.spaces} if isinstance(space, gym.spaces.Dict) else {"pixels": (space.shape, space.dtype)}
            nstate = sh.physics[0].state.shape[1]
            try:
                self._render = RenderPool(env_class, env_kwargs, frames, self.num_envs, nstate, sh.threads)
            except BaseException:  # leave no MuJoCo threads behind a vector env that failed to start
                sh.close()
                raise

        n, stages = self.num_envs, self.task.num_stages
        self._obs = create_empty_array(self.single_observation_space, n=n, fn=np.zeros)
        self._rewards = np.zeros(n, dtype=np.float64)
        self._terminated = np.zeros(n, dtype=np.bool_)
        self._truncated = np.zeros(n, dtype=np.bool_)
        self._stage = np.zeros(n, dtype=np.int64)
        self._stages_done = np.zeros((n, stages), dtype=np.bool_)
        self._completed = np.zeros(n, dtype=np.int64)
        self._success = np.zeros(n, dtype=np.bool_)
        self._potential = np.zeros(n, dtype=np.float64)
        self._unstable = np.zeros(n, dtype=np.bool_)
        self._autoreset = np.zeros(n, dtype=np.bool_)
        self._previous = np.zeros(n, dtype=np.float64)  # each env's potential before the step
        self._extra_info: dict[int, dict[str, Any]] = {}
        #: the family reports the base class's info keys only, so a step writes them into the arrays directly
        self._plain_info = type(first)._info is StageEnv._info
        #: the family's hooks track the stages on the batch's rows: a step copies no env's MjData back out, and
        #: ``envs``, ``call``, ``get_attr``, ``set_attr`` and ``render`` bring them up to date first (``_sync``)
        self._row_tracking = bool(sh.fused and sh.hooks[0].tracks and self._plain_info and (not pixels or self._render is not None))
        self._shard_envs = [self._envs[s] for s in self._slices]
        self._all_ids = [np.arange(s.stop - s.start, dtype=np.int32) for s in self._slices]
        dim = int(first._state_dim()) if self._state_in_obs else 0  # one state buffer per shard: shards may run on threads of their own
        self._state_bufs = [np.empty((s.stop - s.start, dim), dtype=np.float32) for s in self._slices]
        self._started = False
        self._final: dict[int, tuple[Any, dict[str, Any]]] = {}
        space = self.single_action_space
        self._act_low = np.ascontiguousarray(space.low, dtype=np.float32)
        self._act_high = np.ascontiguousarray(space.high, dtype=np.float32)
        self._act_buf = np.zeros((n, *space.shape), dtype=np.float64)  # the clipped actions of a step
        self.closed = False

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        self._check_open()
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset(seed=[...]) needs one seed per env ({n}); got {len(seeds)}.")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"reset() takes only the option 'reset_mask'; got {sorted(options)}.")
        if mask is None:
            mask = np.ones(n, dtype=np.bool_)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a numpy bool array of shape ({n},) with a True; got {mask!r}.")
        elif not self._started and not mask.all():
            raise ValueError("the first reset() must reset every env; pass no reset_mask.")
        self._started = True
        self._terminated[mask] = False
        self._truncated[mask] = False
        self._autoreset[mask] = False
        ids = np.flatnonzero(mask)
        self._sh.each(lambda k: self._reset_shard(k, ids, seeds))
        return self._obs_copy(), self._infos(mask)

    def step(self, actions: Any):
        self._check_open()
        if not self._started:
            raise RuntimeError("call reset() on the vector env before step().")
        resets = self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, bool)
        act = self._check_actions(actions, ~resets)
        self._final.clear()
        self._sh.step(lambda k: self._pre_shard(k, act, resets), lambda k, ids: self._post_shard(k, ids, resets), self.frame_skip)
        infos = self._infos(np.ones(self.num_envs, dtype=np.bool_))
        if self.autoreset_mode == AutoresetMode.SAME_STEP and self._final:
            for i in sorted(self._final):  # as SyncVectorEnv does: an object array and a dict of masked arrays
                final_obs, info = self._final[i]
                infos = self._add_info(infos, {"final_obs": final_obs, "final_info": info}, i)
        self._autoreset = self._terminated | self._truncated
        return self._obs_copy(), self._rewards.copy(), self._terminated.copy(), self._truncated.copy(), infos

    def render(self) -> tuple[np.ndarray | None, ...] | None:
        """The presentation frame of every env (``render_mode="rgb_array"``), rendered on each env's own shard thread."""
        self._check_open()
        if self.render_mode is None:
            gym.logger.warn("StageVectorEnv.render() called without a render_mode; pass render_mode='rgb_array'.")
            return None
        frames: list[Any] = [None] * self.num_envs
        self._sync()

        def shard(k: int) -> None:
            s = self._slices[k]
            for i in range(s.start, s.stop):
                frames[i] = self._envs[i].render()

        self._sh.each(shard)
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        sh = getattr(self, "_sh", None)
        if sh is None or self.closed:
            return

        def shard(k: int) -> None:  # GL contexts are freed on the thread that made them current
            for env in self._envs[self._slices[k]]:
                env.close()

        try:
            sh.each(shard)
        finally:
            try:
                if getattr(self, "_render", None) is not None:
                    self._render.close()
            finally:
                sh.close()

    @property
    def render_processes_alive(self) -> int:
        """Render worker processes still running (pixel envs rendered from the state; 0 after ``close()``)."""
        return 0 if self._render is None else self._render.processes_alive

    @property
    def threads_alive(self) -> int:
        """Python worker threads still running (pixel envs; 0 after ``close()``). MuJoCo's own threads of
        a state env are freed by ``close()`` too."""
        return self._sh.threads_alive

    @property
    def envs(self) -> list[StageEnv]:
        """The envs themselves, each ``MjData`` up to date (see ``_sync``)."""
        self._sync()
        return self._envs

    def _sync(self) -> None:
        """Copy out the ``MjData`` of the envs stepped on the rows since they were last read (row tracking)."""
        if not self._row_tracking or self.closed:
            return
        for shard, envs in zip(self._shards, self._shard_envs):
            if shard.stale.any():
                for j in np.flatnonzero(shard.stale).tolist():
                    if shard.sync(j, envs[j].data):
                        envs[j]._tick += 1

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call method ``name`` (or read attribute ``name``) of every env (on the caller's thread)."""
        out = []
        for env in self.envs:
            attr = getattr(env, name)
            out.append(attr(*args, **kwargs) if callable(attr) else attr)
        return tuple(out)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any) -> None:
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr needs one value per env ({self.num_envs}); got {len(values)}.")
        for env, value in zip(self.envs, values):
            setattr(env, name, value)

    # ------------------------------------------------------------------ shards
    def _reset_shard(self, k: int, ids: np.ndarray, seeds: list[int | None]) -> None:
        s = self._slices[k]
        for i in ids[(ids >= s.start) & (ids < s.stop)].tolist():
            self._reset_one(k, i, seeds[i])

    def _reset_one(self, k: int, i: int, seed: int | None) -> None:
        env = self._envs[i]
        j = i - self._slices[k].start
        obs, info = env.reset(seed=seed)
        self._shards[k].load(j, env.data)
        self._hooks[k].after_reset(j)
        self._write_obs(i, obs)
        self._write_info(i, info)
        self._rewards[i] = 0.0
        self._terminated[i] = self._truncated[i] = False

    def _pre_shard(self, k: int, act: np.ndarray, resets: np.ndarray) -> np.ndarray:
        """Controls of shard ``k``'s stepping envs (those not reset on this step); their local ids."""
        s = self._slices[k]
        r = resets[s]
        if r.any():
            ids = np.flatnonzero(~r).astype(np.int32)
            a = act[s][ids]
        else:  # every env of the shard steps (the common case): no index arrays to build
            ids, a = self._all_ids[k], act[s]
        if len(ids):
            envs, previous, base = self._shard_envs[k], self._previous, s.start
            for j in ids.tolist():
                previous[base + j] = envs[j]._potential
            self._hooks[k].apply_actions(ids, a)
            self._hooks[k].push(ids)
        return ids

    def _post_shard(self, k: int, ids: np.ndarray, resets: np.ndarray) -> None:
        """After shard ``k``'s physics: each env's stage tracking, observation, reward and info; the resets."""
        s = self._slices[k]
        shard, hooks, envs = self._shards[k], self._hooks[k], self._shard_envs[k]
        if len(ids):
            local = ids.tolist()
            if self._row_tracking:  # every env's stages on the rows at once; their MjData stay behind
                completed, unstable = hooks.track(ids)
                shard.mark_stale(ids)
            else:
                completed, unstable = hooks.track_each(ids)
            tracked = list(zip(completed.tolist(), unstable.tolist()))
            state_rows = None
            if self._state_in_obs:
                state_rows = self._state_bufs[k][: len(local)]
                hooks.state_obs(ids, state_rows)
            frames = self._render_frames(k, ids) if self._render is not None else {}
            previous, base = self._previous, s.start
            for row, j in enumerate(local):
                completed, unstable = tracked[row]
                i = base + j
                state = None if state_rows is None else state_rows[row]
                self._finish_one(i, envs[j], completed, unstable, float(previous[i]), state, frames.get(j))
        if resets[s].any():
            for j in np.flatnonzero(resets[s]).tolist():
                self._reset_one(k, s.start + j, None)

    def _render_frames(self, k: int, ids: np.ndarray) -> dict[int, dict[str, np.ndarray]]:
        """The camera frames of shard ``k``'s envs ``ids`` (local ids), rendered by the render workers from
        their state rows (shared memory); every frame is what the env itself renders (see RenderPool)."""
        pool, s, phys = self._render, self._slices[k], self._shards[k]
        local = ids.tolist()
        gids = [s.start + j for j in local]
        pool.states[gids] = phys.state[local]
        pool.start(gids)
        pool.wait()
        return {j: {key: arr[i].copy() for key, arr in pool.images.items()} for j, i in zip(local, gids)}

    def _finish_one(
        self, i: int, env: StageEnv, completed: int, unstable: bool, previous: float, state: np.ndarray | None, frame: dict[str, np.ndarray] | None = None
    ) -> None:
        """The rest of :meth:`StageEnv.step` and of Gymnasium's ``TimeLimit`` for env ``i`` (``frame``: its
        camera images when already rendered)."""
        terminated = env._stage == env._num_stages
        if terminated or unstable:
            env._needs_reset = True
        reward = env_reward(env.reward_type, completed, previous, env._potential)
        obs = self._env_obs(env, state, frame)
        if unstable or not env._obs_finite(obs):
            unstable, env._needs_reset = True, True
            obs = env._safe_obs(obs)
        truncated = unstable or env._elapsed >= self.max_episode_steps
        if self.autoreset_mode == AutoresetMode.SAME_STEP and (terminated or truncated):
            final = {key: np.array(v) for key, v in obs.items()} if isinstance(obs, dict) else np.array(obs)  # off the reused buffers
            self._final[i] = (final, env._info(completed, unstable=unstable))
            self._reset_one(self._shard_of(i), i, None)
        elif self._plain_info:  # the base class's info: its terms straight into the arrays, no dict between
            self._write_obs(i, obs)
            self._stage[i] = env._stage
            self._stages_done[i] = env._stages_done
            self._completed[i] = completed
            self._success[i] = env._stage == env._num_stages
            self._potential[i] = env._potential
            self._unstable[i] = unstable
        else:
            self._write_obs(i, obs)
            self._write_info(i, env._info(completed, unstable=unstable))
        self._rewards[i] = reward
        self._terminated[i] = terminated
        self._truncated[i] = truncated

    @staticmethod
    def _env_obs(env: StageEnv, state: np.ndarray | None, frame: dict[str, np.ndarray] | None = None) -> Any:
        """The env's observation, with the state part (if any) from the batched hooks and the camera part
        from ``frame`` (rendered here if None)."""
        if env.obs_mode == "state":
            return state
        if env.obs_mode == "pixels":
            if frame is None:
                return env._get_obs()
            return frame if env.depth else frame["pixels"]
        obs = env._image_obs() if frame is None else dict(frame)
        obs["state"] = state
        return obs

    # ------------------------------------------------------------------ helpers
    @property
    def _state_in_obs(self) -> bool:
        return self._envs[0].obs_mode in ("state", "pixels+state")

    @property
    def single_state_dim(self) -> int:
        return int(self._envs[0]._state_dim())

    def _shard_of(self, i: int) -> int:
        for k, s in enumerate(self._slices):
            if s.start <= i < s.stop:
                return k
        raise IndexError(i)

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError("this StageVectorEnv is closed; make a new one.")

    def _check_actions(self, actions: Any, rows: np.ndarray) -> np.ndarray:
        """The actions as float64, clipped into the action box (one compiled pass, into a buffer reused every
        step); a clear error for a wrong type, dtype or shape, or a non-finite action of an env in ``rows``."""
        shape = self._act_buf.shape
        arr = actions
        if not isinstance(arr, np.ndarray):
            try:
                arr = np.asarray(actions)
            except Exception as exc:  # noqa: BLE001
                raise ValueError(f"{self.task.env_id}: actions must be an array of shape {shape}; got {actions!r}.") from exc
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"{self.task.env_id}: actions must be a real-valued float array of shape {shape} (e.g. np.float32); got dtype {arr.dtype}.")
        if arr.shape != shape:
            raise ValueError(f"{self.task.env_id}: actions must have shape {shape} (num_envs x action dim, see env.action_space); got {arr.shape}.")
        if arr.dtype != np.float32 and arr.dtype != np.float64:
            arr = arr.astype(np.float64)
        bad = clip_actions(arr, self._act_low, self._act_high, rows, self._act_buf)
        if bad >= 0:
            finite = np.isfinite(arr)
            env_i = [i for i in range(self.num_envs) if rows[i] and not finite[i].all()]
            raise ValueError(f"{self.task.env_id}: actions of envs {env_i} contain NaN or inf; actions must be finite (out-of-range values are clipped).")
        return self._act_buf

    def _write_obs(self, i: int, obs: Any) -> None:
        if isinstance(self._obs, dict):
            for key, value in obs.items():
                self._obs[key][i] = value
        else:
            self._obs[i] = obs

    def _write_info(self, i: int, info: dict[str, Any]) -> None:
        self._stage[i] = info["stage"]
        self._stages_done[i] = info["stages_done"]
        self._completed[i] = info["stage_completed"]
        self._success[i] = info["is_success"]
        self._potential[i] = info["potential"]
        self._unstable[i] = info["sim_unstable"]
        if len(info) > len(_GROUND_TRUTH):  # a task's own terms (e.g. a loader's bucket fill)
            self._extra_info[i] = {k: v for k, v in info.items() if k not in _GROUND_TRUTH}

    def _infos(self, mask: np.ndarray) -> dict[str, Any]:
        """The ground truth as Gymnasium's vector envs batch it: an array per key, a ``_key`` mask beside it."""
        out: dict[str, Any] = {}
        every = bool(mask.all())  # step() reports every env; reset() may report some
        for key, values in (
            ("stage", self._stage),
            ("stages_done", self._stages_done),
            ("stage_completed", self._completed),
            ("is_success", self._success),
            ("potential", self._potential),
            ("sim_unstable", self._unstable),
        ):
            arr = values.copy()
            if not every:
                arr[~mask] = 0
            out[key] = arr
            out[f"_{key}"] = mask.copy()
        if self._extra_info:
            for i in np.flatnonzero(mask).tolist():
                extra = self._extra_info.get(i)
                if extra:
                    out = self._add_info(out, extra, i)
        return out

    def _obs_copy(self) -> Any:
        if isinstance(self._obs, dict):
            return {k: v.copy() for k, v in self._obs.items()}
        return self._obs.copy()

    def __repr__(self) -> str:
        return f"StageVectorEnv({self.task.env_id}, num_envs={self.num_envs}, num_threads={self.num_threads})"


def _class_of(env_id: str) -> type[StageEnv]:
    """The env class of a registered id, or of a ``"module:Class"`` entry point."""
    if ":" in env_id and "/" not in env_id:
        return gym.envs.registration.load_env_creator(env_id)
    spec = gym.spec(env_id)
    entry = spec.entry_point
    return gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry


class VectorEntryPoint:
    """The ``vector_entry_point`` of a registered stagegym id: builds a :class:`StageVectorEnv` of the
    env class named by ``entry_point`` (imported on first use, like Gymnasium's string entry points)."""

    def __init__(self, entry_point: str) -> None:
        self.entry_point = entry_point

    def __call__(self, num_envs: int = 1, **kwargs: Any) -> StageVectorEnv:
        env_class = gym.envs.registration.load_env_creator(self.entry_point)
        return StageVectorEnv(env_class, num_envs, **kwargs)

    def __repr__(self) -> str:
        return f"VectorEntryPoint({self.entry_point!r})"


def vector_entry_point(entry_point: str) -> str:
    """The ``vector_entry_point`` string registered beside an env class's ``"module:Class"`` entry point.

    A string, not the :class:`VectorEntryPoint` object itself, so that the env spec stays plain data
    (``EnvSpec.to_json``, as Minari and ``gymnasium.pprint_registry`` use it): Gymnasium resolves it with
    ``getattr`` on this module, whose ``__getattr__`` builds the creator.
    """
    module, _, cls = entry_point.partition(":")
    if not module or not cls or "|" in entry_point:
        raise ValueError(f"entry point must be 'module:Class'; got {entry_point!r}.")
    return f"{__name__}:batched|{module}|{cls}"


def __getattr__(name: str) -> Any:
    if name.startswith("batched|"):
        _, module, cls = name.split("|")
        return VectorEntryPoint(f"{module}:{cls}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BatchedHooks", "StageVectorEnv", "VectorEntryPoint", "vector_entry_point"]
