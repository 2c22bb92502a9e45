"""StageEnv: the Gymnasium base class of every stagegym environment.

A StageEnv owns one MuJoCo model and data, steps the physics, keeps the ground-truth stage
progress of its task, builds observations in the requested mode and guards against bad input and
diverging physics. Robot families (``envs/abb``, ...) subclass it to add a robot and a controller;
tasks subclass those to add props, randomisation, stage predicates and a scripted expert.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar, Literal, NamedTuple

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from gymnasium.utils import EzPickle

from stagegym.contracts import Expert
from stagegym.envs.guards import DIVERGENCE_WARNINGS, action_bounds, check_action, obs_finite, safe_obs
from stagegym.sim.kernels import divergence
from stagegym.sim.render import CameraRenderer
from stagegym.sim.state import get_physics_state, physics_state_size, set_physics_state
from stagegym.spec import TaskSpec

ObsMode = Literal["state", "pixels", "pixels+state"]
RewardType = Literal["sparse", "dense"]
OBS_MODES: tuple[str, ...] = ("state", "pixels", "pixels+state")
REWARD_TYPES: tuple[str, ...] = ("sparse", "dense")


def env_reward(kind: str, completed: int, potential_before: float, potential_after: float) -> float:
    """The simulator's own reward of one step, the one formula every part uses.

    ``"sparse"``: +1 on the step that completes a stage (``completed >= 0``), else 0.
    ``"dense"``: potential-based shaping ``Phi(s') - Phi(s)`` (Ng et al. 1999, gamma = 1).
    """
    if kind == "sparse":
        return 1.0 if completed >= 0 else 0.0
    if kind == "dense":
        return float(potential_after) - float(potential_before)
    raise ValueError(f"reward kind must be one of {REWARD_TYPES}; got {kind!r}.")


class SimStep(NamedTuple):
    """What :meth:`StageEnv.simulate` reports: the stage completed on the step (or -1), whether the
    physics diverged, and whether the task is now complete."""

    completed: int
    unstable: bool
    terminated: bool


class StageEnv(gym.Env, EzPickle, ABC):
    """Base class: physics stepping, stage tracking, observations, guards, state save/restore.

    Subclasses implement the ``_build_model``, ``_reset_sim``, ``_apply_action``, ``_state_obs``,
    ``_stage_predicate`` and ``_stage_progress`` hooks and :meth:`expert`, and may carry extra
    (non-physics) state through ``_extra_state`` / ``_set_extra_state`` so that :meth:`get_state`
    stays exact. A robot family adds its own constructor kwargs (e.g. ``control``) in front of
    ``**kwargs`` and reports them from ``_family_kwargs``; the kwargs below are written here only.

    Arguments (every stagegym env):
        obs_mode: ``"state"``, ``"pixels"`` or ``"pixels+state"``; depth: add a depth image (pixel modes);
        width, height: observation image size; camera: observation camera (default ``task.cameras[0]``);
        render_mode: None or ``"rgb_array"`` (the presentation camera at ``render_width x render_height``);
        reward_type: ``"sparse"`` or ``"dense"`` (below).

    Planner face (public; planners, agents and reward wrappers use these and nothing private):
        :meth:`get_state` / :meth:`set_state` (exact, validated), :meth:`simulate` (one control step of
        physics and stage tracking, no observation), :meth:`observe` and :meth:`ground_truth` (build the
        observation / info only when needed), :attr:`potential`, :attr:`elapsed_steps`, :attr:`episode`
        and :attr:`episode_start`, :meth:`stage_holds` / :meth:`stage_shaping` (one stage's predicate
        and shaping term), :meth:`observe_state` (the state observation whatever the obs mode: what a
        state-based policy prior reads inside a pixel planner), :meth:`copy` (a twin from the same kwargs,
        in the same state) and :attr:`init_kwargs`. The scripted expert is :meth:`expert`.

    Rewards (``reward_type``):
        * ``"sparse"``: +1 on the step a stage is completed, else 0. The return of an episode is the
          number of stages completed.
        * ``"dense"``: potential-based shaping ``Phi(s') - Phi(s)`` with
          ``Phi = (stages done + progress of the current stage) / num_stages`` in ``[0, 1]``;
          the return of an episode is ``Phi(final) - Phi(initial)``, so shaping cannot change which
          policy is optimal. The potential is reported as ``info["potential"]``.

    Ground truth in ``info`` (for evaluation and oracles; learned rewards never read it):
        ``stage`` (int, stages done in order), ``stages_done`` (bool array),
        ``stage_completed`` (index completed on this step or -1), ``is_success`` (bool),
        ``sim_unstable`` (bool).

    Diverging physics (a MuJoCo divergence warning, a non-finite state, or an observation that is not
    finite) ends the episode: ``truncated=True``, ``info["sim_unstable"]=True``, and the observation
    returned is still finite and inside :attr:`observation_space` (see :meth:`_safe_obs`).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}
    task: ClassVar[TaskSpec]
    frame_skip: ClassVar[int] = 25
    #: depth observations are metres from the camera, clipped here (the background is the far plane)
    max_depth: ClassVar[float] = 3.0
    #: the batched vector env steps each env of this class on its own model and data (as it does for a
    #: family that overrides ``_simulate``) instead of MuJoCo's batched rollout: set by families whose
    #: model is edited while an episode runs (physics or looks). A family that leaves it unset promises
    #: that its physics and its camera frames follow from the state row alone, which the batched env
    #: relies on twice: one ``mujoco.batch`` steps all its envs, and worker processes render their frames
    #: from the state rows (``stagegym.envs.render_pool``)
    own_physics: ClassVar[bool] = False

    def __init__(
        self,
        *,
        obs_mode: ObsMode = "state",
        depth: bool = False,
        width: int = 64,
        height: int = 64,
        camera: str | None = None,
        render_mode: str | None = None,
        render_width: int = 256,
        render_height: int = 256,
        reward_type: RewardType = "sparse",
    ) -> None:
        env_id = self.task.env_id
        if obs_mode not in OBS_MODES:
            raise ValueError(f"{env_id}: obs_mode={obs_mode!r} is not one of {OBS_MODES}.")
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"{env_id}: reward_type={reward_type!r} is not one of {REWARD_TYPES}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"{env_id}: render_mode={render_mode!r} is not supported; use one of "
                f"{self.metadata['render_modes']} or None."
            )
        if depth and obs_mode == "state":
            raise ValueError(f"{env_id}: depth=True needs a pixel observation; use obs_mode='pixels' or 'pixels+state'.")
        for label, value in (("width", width), ("height", height), ("render_width", render_width), ("render_height", render_height)):
            if not isinstance(value, (int, np.integer)) or not 16 <= int(value) <= 1024:
                raise ValueError(f"{env_id}: {label}={value!r} must be an integer between 16 and 1024.")
        camera = camera if camera is not None else self.task.cameras[0]
        if camera not in self.task.cameras:
            raise ValueError(f"{env_id}: camera={camera!r} is not one of {self.task.cameras}.")

        self.obs_mode = obs_mode
        self.depth = bool(depth)
        self.width, self.height = int(width), int(height)
        self.camera = camera
        self.render_mode = render_mode
        self.render_width, self.render_height = int(render_width), int(render_height)
        self.reward_type = reward_type
        self._init_kwargs: dict[str, Any] = {
            **self._family_kwargs(),
            "obs_mode": obs_mode,
            "depth": self.depth,
            "width": self.width,
            "height": self.height,
            "camera": camera,
            "render_mode": render_mode,
            "render_width": self.render_width,
            "render_height": self.render_height,
            "reward_type": reward_type,
        }
        EzPickle.__init__(self, **self._init_kwargs)

        self.model = self._build_model()
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, self.width, self.render_width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, self.height, self.render_height)
        self.data = mujoco.MjData(self.model)
        self.metadata = {**self.metadata, "render_fps": int(round(self.task.control_hz))}
        self._physics_size = physics_state_size(self.model)

        self._obs_renderer = CameraRenderer(self.model, camera, self.width, self.height, fast=True)
        self._render_renderer = CameraRenderer(
            self.model, self.task.presentation_camera, self.render_width, self.render_height, fast=False
        )

        self.action_space = self._make_action_space()
        self._action_low, self._action_high = action_bounds(self.action_space)
        self.observation_space = self._make_observation_space()

        n = self.task.num_stages
        self._stages_done = np.zeros(n, dtype=bool)
        self._num_stages = n
        self._stage = 0  # == count_nonzero(_stages_done), kept beside it: read several times a step
        self._elapsed = 0
        self._episode = 0
        self._needs_reset = True
        self._potential = 0.0
        self._divergence_seen = 0
        #: bumped whenever the physics state changes, so per-state memos know when to forget
        self._tick = 0

    # ------------------------------------------------------------------ hooks for subclasses
    @abstractmethod
    def _build_model(self) -> mujoco.MjModel:
        """Compose and compile the model (robot + scene + props)."""

    @abstractmethod
    def _make_action_space(self) -> spaces.Box: ...

    @abstractmethod
    def _state_dim(self) -> int: ...

    @abstractmethod
    def _reset_sim(self, rng: np.random.Generator) -> None:
        """Put ``self.data`` in a randomised initial state (after ``mj_resetData``)."""

    @abstractmethod
    def _apply_action(self, action: np.ndarray) -> None:
        """Turn a validated, clipped action into actuator controls."""

    @abstractmethod
    def _state_obs(self) -> np.ndarray:
        """Low-dimensional observation, float32, fresh array."""

    @abstractmethod
    def _stage_predicate(self, stage: int) -> bool:
        """Whether stage ``stage`` is physically achieved in the current state."""

    @abstractmethod
    def _stage_progress(self, stage: int) -> float:
        """Shaping term in [0, 1) for the stage being worked on."""

    def _family_kwargs(self) -> dict[str, Any]:
        """The robot family's own constructor kwargs (set as attributes before ``super().__init__``)."""
        return {}

    @abstractmethod
    def expert(self, noise: float = 0.0, mistake: str | None = None, seed: int | None = None) -> Expert:
        """A scripted expert for the current episode (make it after ``reset``); ``mistake`` names a failure
        mode that fails one stage on purpose (the negatives reward models must learn to reject)."""

    @classmethod
    def _batched_hooks(cls) -> type | None:
        """The family's vectorised hooks for the batched vector env (a subclass of
        ``stagegym.envs.vector.BatchedHooks``), or None: then the batched env runs this class's own
        per-env hooks in Python for each env while the physics of all envs still runs batched on
        MuJoCo's threads, which is exact for any family."""
        return None

    def _after_physics(self) -> None:
        """Called after each control step's physics, before stage checks (e.g. to latch events)."""

    def _extra_state(self) -> np.ndarray:
        """Non-physics state that influences future steps (controller targets, latched events)."""
        return np.zeros(0)

    def _set_extra_state(self, extra: np.ndarray) -> None:
        del extra

    # ------------------------------------------------------------------ spaces
    def _make_observation_space(self) -> spaces.Space:
        state = spaces.Box(-np.inf, np.inf, shape=(self._state_dim(),), dtype=np.float32)
        pixels = spaces.Box(0, 255, shape=(self.height, self.width, 3), dtype=np.uint8)
        depth = spaces.Box(0.0, self.max_depth, shape=(self.height, self.width, 1), dtype=np.float32)
        if self.obs_mode == "state":
            return state
        if self.obs_mode == "pixels" and not self.depth:
            return pixels
        parts: dict[str, spaces.Space] = {"pixels": pixels}
        if self.depth:
            parts["depth"] = depth
        if self.obs_mode == "pixels+state":
            parts["state"] = state
        return spaces.Dict(parts)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"{self.task.env_id}: reset() takes no options, got {sorted(options)}.")
        mujoco.mj_resetData(self.model, self.data)
        self._tick += 1
        self._reset_sim(self.np_random)
        mujoco.mj_forward(self.model, self.data)
        self._stages_done[:] = False
        self._stage = 0
        self._elapsed = 0
        self._episode += 1
        self._needs_reset = False
        self._divergence_seen = self._divergence_count()
        self._potential = self._compute_potential()
        return self._get_obs(), self._info(-1, unstable=False)

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError(f"{self.task.env_id}: call reset() before step() (and again after an episode ends).")
        action = self._check_action(action)
        previous = self._potential
        completed, unstable, terminated = self.simulate(action)
        reward = env_reward(self.reward_type, completed, previous, self._potential)
        obs = self._get_obs()
        if unstable or not self._obs_finite(obs):
            # a state that yields NaN/inf (or float32 overflow) cannot be continued from either
            unstable, self._needs_reset = True, True
            obs = self._safe_obs(obs)
        return obs, reward, terminated, unstable, self._info(completed, unstable=unstable)

    def simulate(self, action: np.ndarray, *, check: bool = False) -> SimStep:
        """One control step of physics and stage tracking, without an observation or info: the planners' step.

        ``action`` must be a float64 array inside the action box (``check=True`` validates and clips it as
        :meth:`step` does). The state ends exactly as after :meth:`step` with the same action (tests check
        it bit for bit); the step's reward is :func:`env_reward` of ``completed`` and the change of
        :attr:`potential`. A step that diverges or completes the task ends the episode, as in :meth:`step`.
        """
        if check:
            action = self._check_action(action)
        completed, unstable = self._advance(action)
        terminated = self._stage == self._num_stages
        if terminated or unstable:
            self._needs_reset = True
        return SimStep(completed, unstable, terminated)

    def _advance(self, action: np.ndarray) -> tuple[int, bool]:
        """Physics, divergence check and stage tracking of one control step (see :meth:`simulate`)."""
        self._apply_action(action)
        self._simulate()
        return self._track_step()

    def _track_step(self) -> tuple[int, bool]:
        """Everything a control step does after its physics: step count, divergence check, the
        ``_after_physics`` hook, stage tracking and the potential. Split from :meth:`_advance` so that the
        batched vector env (``stagegym.envs.vector``), which runs the physics of many envs on MuJoCo's
        threads, finishes each env's step with this very code."""
        self._elapsed += 1
        unstable = self._physics_diverged()
        completed = -1
        if not unstable:
            self._after_physics()
            k = self._stage
            if k < self._num_stages and self._stage_predicate(k):
                self._stages_done[k] = True
                self._stage = k + 1
                completed = k
            self._potential = self._compute_potential()
        return completed, unstable

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                f"{self.task.env_id}: render() called without a render_mode; pass render_mode='rgb_array' to make()."
            )
            return None
        return self._render_renderer.rgb(self.data)

    def camera_frame(self) -> np.ndarray:
        """The observation camera's current image (uint8 HxWx3), whatever the obs_mode.

        For rewards that look at pixels while the policy acts on the state (e.g. a
        time-contrastive reward driving a state-based RL agent).
        """
        return self._obs_renderer.rgb(self.data)

    def close(self) -> None:
        self._obs_renderer.close()
        self._render_renderer.close()

    # ------------------------------------------------------------------ ground truth and state
    @property
    def stage(self) -> int:
        """Number of stages done, in order (== index of the stage being worked on)."""
        return self._stage

    @property
    def potential(self) -> float:
        """``Phi = (stages done + shaping progress of the current stage) / num_stages`` in [0, 1]."""
        return float(self._potential)

    @property
    def elapsed_steps(self) -> int:
        """Control steps since the last reset."""
        return int(self._elapsed)

    @property
    def episode(self) -> int:
        """How many times the env was reset (0 before the first reset)."""
        return int(self._episode)

    @property
    def episode_start(self) -> bool:
        """Whether no step was taken since the last reset."""
        return self._elapsed == 0 and self._episode > 0

    @property
    def init_kwargs(self) -> dict[str, Any]:
        """The constructor kwargs this env was made with (a copy); ``type(env)(**env.init_kwargs)`` is a twin."""
        return dict(self._init_kwargs)

    def stage_holds(self, stage: int) -> bool:
        """Whether stage ``stage``'s physical predicate holds now (not latched, unlike ``info["stage"]``)."""
        self._check_stage(stage)
        return bool(self._stage_predicate(stage))

    def stage_shaping(self, stage: int) -> float:
        """Stage ``stage``'s shaping progress now, clipped to [0, 0.999] (the term of :attr:`potential`)."""
        self._check_stage(stage)
        return min(max(float(self._stage_progress(stage)), 0.0), 0.999)

    def _check_stage(self, stage: int) -> None:
        if not 0 <= int(stage) < self.task.num_stages:
            raise ValueError(f"{self.task.env_id}: stage must be in [0, {self.task.num_stages}); got {stage}.")

    def observe(self) -> Any:
        """The observation of the current state, as :meth:`step` would return it (fresh arrays)."""
        obs = self._get_obs()
        if isinstance(obs, dict):
            return {k: np.array(v, copy=True) for k, v in obs.items()}
        return np.array(obs, copy=True)

    def observe_state(self) -> np.ndarray:
        """The state observation of the current state (float32, a fresh array), whatever :attr:`obs_mode` is:
        what ``obs_mode="state"`` (or the ``state`` key of ``"pixels+state"``) would return. Terms a family
        reads from the last physics substep (the loader's actuator forces) are, after :meth:`set_state`,
        those its ``mj_forward`` recomputes, not the ones the step that reached the state observed."""
        return np.array(self._state_obs(), dtype=np.float32, copy=True)

    def ground_truth(self, completed: int = -1, *, unstable: bool = False) -> dict[str, Any]:
        """The ``info`` dict of the current state (``completed``: the stage the last step completed, or -1)."""
        return self._info(completed, unstable=unstable)

    def copy(self, **overrides: Any) -> StageEnv:
        """A twin env: same class and constructor kwargs (``overrides`` replace some, e.g.
        ``render_mode=None`` or ``obs_mode="pixels"``), in the same state as this one if it was reset.

        Overrides that change the model (and so the state's size) are refused with a ValueError.
        """
        kwargs = {**self._init_kwargs, **overrides}
        twin = type(self)(**kwargs)
        twin.reset(seed=0)
        if twin.get_state().shape != self.get_state().shape:
            twin.close()
            raise ValueError(
                f"{self.task.env_id}: copy({overrides!r}) builds a model with another state size; "
                "only kwargs that keep the model (obs mode, image size, camera, render mode, reward type) may change."
            )
        if self._episode > 0:
            twin.set_state(self.get_state())
            twin._episode = self._episode
        return twin

    def _compute_potential(self) -> float:
        k, n = self._stage, self._num_stages
        if k >= n:
            return 1.0
        progress = min(max(float(self._stage_progress(k)), 0.0), 0.999)
        return (k + progress) / n

    def _info(self, completed: int, *, unstable: bool) -> dict[str, Any]:
        return {
            "stage": self._stage,
            "stages_done": self._stages_done.copy(),
            "stage_completed": int(completed),
            "is_success": self._stage == self._num_stages,
            "potential": float(self._potential),
            "sim_unstable": bool(unstable),
        }

    def get_state(self) -> np.ndarray:
        """Flat float64 snapshot of everything that determines the future: physics, stage progress,
        step count and controller/task memory. :meth:`set_state` restores it exactly."""
        return np.concatenate(
            [
                get_physics_state(self.model, self.data),
                self._stages_done.astype(np.float64),
                [float(self._elapsed), float(self._potential)],
                np.asarray(self._extra_state(), dtype=np.float64),
            ]
        )

    def set_state(self, state: np.ndarray) -> None:
        try:
            state = np.asarray(state, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.task.env_id}: set_state expects a flat float array from get_state(); got {type(state).__name__}.") from exc
        expected = self.get_state().shape
        if state.shape != expected:
            raise ValueError(
                f"{self.task.env_id}: set_state expects a flat array of shape {expected} from get_state() "
                f"of the same env and kwargs; got shape {state.shape}."
            )
        bad = ~np.isfinite(state)
        if bad.any():
            raise ValueError(
                f"{self.task.env_id}: set_state got NaN or inf at index {np.flatnonzero(bad)[:10].tolist()}; "
                "a state must be finite (pass an array from get_state())."
            )
        n, p = self.task.num_stages, self._physics_size
        set_physics_state(self.model, self.data, state[:p])
        self._tick += 1
        self._stages_done[:] = state[p : p + n] > 0.5
        self._stage = int(np.count_nonzero(self._stages_done))
        self._elapsed = int(state[p + n])
        self._potential = float(state[p + n + 1])
        self._set_extra_state(state[p + n + 2 :])
        self._needs_reset = bool(self._stages_done.all())
        # a restored state starts with no divergence behind it, as after a reset: MuJoCo's own reset of a diverged
        # simulation clears its counters and counts 1, so a count left from before would hide the next divergence
        self.data.warning.number[DIVERGENCE_WARNINGS] = 0
        self._divergence_seen = self._divergence_count()

    # ------------------------------------------------------------------ internals
    def _check_action(self, action: Any) -> np.ndarray:
        return check_action(self.task.env_id, self.action_space, action, self._action_low, self._action_high)

    def _simulate(self) -> None:
        """Advance ``frame_skip`` physics steps, leaving positions, contacts and Jacobians current.

        The data always holds the position/velocity stage (mj_step1) of the current state, as
        after mj_forward, so observations, stage checks and the controller read the state that
        the next step starts from. Splitting the last step (mj_step2 now, mj_step1 of the new
        state at the end) costs exactly ``frame_skip`` physics steps, with no extra mj_forward.
        """
        m, d = self.model, self.data
        self._tick += 1
        mujoco.mj_step2(m, d)  # finishes the step whose first half ran at the end of the last call
        if self.frame_skip > 1:
            mujoco.mj_step(m, d, nstep=self.frame_skip - 1)
        mujoco.mj_step1(m, d)

    def _divergence_count(self) -> int:
        w, qpos, qvel, mocap, _ = self._data_views()
        return int(divergence(w, DIVERGENCE_WARNINGS, qpos, qvel, mocap)[0])

    def _data_views(self) -> tuple[Any, ...]:
        """Views of ``self.data`` read every step (warning counters, qpos, qvel, mocap_pos), made once:
        an MjData never moves its arrays, and building a view costs as much as the check itself."""
        views = self.__dict__.get("_views_of_data")
        if views is None or views[-1] is not self.data:
            d = self.data
            views = (d.warning.number, d.qpos, d.qvel, d.mocap_pos, d)
            self._views_of_data = views
        return views

    def _physics_diverged(self) -> bool:
        w, qpos, qvel, mocap, _ = self._data_views()
        count, finite = divergence(w, DIVERGENCE_WARNINGS, qpos, qvel, mocap)
        diverged = count > self._divergence_seen
        self._divergence_seen = count
        return diverged or not finite

    @staticmethod
    def _obs_finite(obs: Any) -> bool:
        return obs_finite(obs)

    def _safe_obs(self, obs: Any) -> Any:
        return safe_obs(obs, self.observation_space, self.max_depth)

    def _get_obs(self):
        if self.obs_mode == "state":
            return self._state_obs()
        obs = self._image_obs()
        if self.obs_mode == "pixels" and not self.depth:
            return obs["pixels"]
        if self.obs_mode == "pixels+state":
            obs["state"] = self._state_obs()
        return obs

    def _image_obs(self) -> dict[str, np.ndarray]:
        """The camera part of a pixel observation: ``pixels`` and, with ``depth=True``, ``depth``."""
        if self.depth:
            rgb, depth = self._obs_renderer.rgb_depth(self.data)
            np.minimum(depth, self.max_depth, out=depth)
            return {"pixels": rgb, "depth": depth}
        return {"pixels": self._obs_renderer.rgb(self.data)}
