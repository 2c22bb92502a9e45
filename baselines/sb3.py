"""Any Stable-Baselines3 algorithm as a benchmark agent, with per-stage evaluation.

The same env + reward works from plain Gymnasium code too (RLlib, CleanRL, TorchRL users)::

    import gymnasium as gym, stagegym
    from stagegym.wrappers import make_reward
    env = make_reward("dense", gym.make("stagegym/PushBall-v0"))   # or a learned reward plugin
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    # reward: the plugin's; info["env_reward"]: the env's own; info["stage"]: ground truth
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from stagegym.contracts import Agent, Budget, CurvePoint, EnvFactory, Obs, Policy, as_policy

ALGORITHMS = ("ppo", "sac", "td3", "a2c", "ddpg")
#: how the ``n_envs`` training envs run: one after the other, in subprocesses, or as one batched vector env
#: (``stagegym.envs.vector``: one process, physics on MuJoCo's threads; the env's own sparse/dense reward)
VEC_ENVS = ("dummy", "subproc", "batched")


def policy_for(space: spaces.Space) -> str:
    """The SB3 policy class name that fits an observation space."""
    if isinstance(space, spaces.Dict):
        return "MultiInputPolicy"
    if isinstance(space, spaces.Box) and len(space.shape) == 3 and space.dtype == np.uint8:
        return "CnnPolicy"
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        return "MlpPolicy"
    raise ValueError(f"no SB3 policy fits observation space {space}; use obs_mode 'state', 'pixels' or 'pixels+state'.")


def evaluate_stages(env: gym.Env, act: Policy, episodes: int, seed: int) -> dict[str, Any]:
    """Run ``episodes`` evaluation episodes; return per-stage and overall success rates and mean return.

    ``act`` is a :class:`~stagegym.contracts.Policy` (reset after every env reset) or a plain function."""
    policy = as_policy(act)
    n_stages = env.unwrapped.task.num_stages
    done = np.zeros((episodes, n_stages), dtype=bool)
    returns = np.zeros(episodes)
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        policy.reset()
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            returns[ep] += float(reward)
            if terminated or truncated:
                break
        done[ep] = info["stages_done"]
    return {
        "stage_success": done.mean(axis=0).tolist(),
        "success": float(done.all(axis=1).mean()),
        "return": float(returns.mean()),
    }


def _callbacks(agent: SB3Agent, make_env: EnvFactory, budget: Budget, seed: int):
    from stable_baselines3.common.callbacks import BaseCallback

    class StageEval(BaseCallback):
        """Evaluates per-stage success every ``eval_freq`` steps, logs it (TensorBoard/CSV) and keeps
        the learning curve (``agent.curve``); stops training once the wall-time budget is spent."""

        def __init__(self) -> None:
            super().__init__()
            self.eval_env = make_env()
            self.t0 = time.perf_counter()
            self.next_eval = agent.eval_freq

        def _on_step(self) -> bool:
            if agent.eval_freq and self.num_timesteps >= self.next_eval:
                self.next_eval += agent.eval_freq
                res = evaluate_stages(self.eval_env, agent.policy(self.eval_env), agent.eval_episodes, seed=10_000 + seed)
                point: CurvePoint = {"env_steps": float(self.num_timesteps), "success": res["success"], "return": res["return"]}
                for k, rate in enumerate(res["stage_success"]):
                    self.logger.record(f"eval/stage_{k}_success", rate)
                    point[f"stage_{k}_success"] = float(rate)
                self.logger.record("eval/success", res["success"])
                self.logger.record("eval/return", res["return"])
                agent.curve.append(point)
            return time.perf_counter() - self.t0 < budget.wall_time_s

    return StageEval()


def batched_vec_env(make_env: EnvFactory, n_envs: int) -> Any:
    """SB3's ``VecEnv`` over one batched vector env of the run's task (``vec_env="batched"``), monitored.

    The batched env computes the env's own reward, so it stands in for the ``sparse`` and ``dense`` rewards
    only; a learned reward wraps and scores single envs, and needs ``vec_env="dummy"`` or ``"subproc"``."""
    from stable_baselines3.common.vec_env import VecMonitor

    from stagegym.baselines.vec import BatchedVecEnv

    env_id, reward = getattr(make_env, "env_id", None), getattr(make_env, "reward", None)
    if env_id is None or reward is None:
        raise ValueError(
            "vec_env='batched' needs the bench's env factory (with env_id, reward, env_kwargs); "
            f"got {make_env!r}. Use vec_env='dummy' or 'subproc' with a plain factory."
        )
    if reward not in ("sparse", "dense"):
        raise ValueError(
            f"vec_env='batched' runs the env's own reward (sparse or dense), not the learned reward {reward!r}, "
            "which wraps single envs: use vec_env='dummy' or 'subproc' for it."
        )
    env_kwargs = {**dict(getattr(make_env, "env_kwargs", {}) or {}), "reward_type": reward}
    return VecMonitor(BatchedVecEnv(env_id, n_envs, env_kwargs=env_kwargs))


class SB3Policy:
    """The deterministic action of a trained SB3 model (its policies keep no episodic memory, so
    :meth:`reset` has nothing to clear)."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def __call__(self, obs: Obs) -> np.ndarray:
        action, _ = self.model.predict(obs, deterministic=True)
        return action

    def reset(self) -> None:
        return None


class SB3Agent(Agent):
    """A Stable-Baselines3 algorithm by name (``ppo``, ``sac``, ``td3``, ``a2c``, ``ddpg``).

    The policy class follows the observation space (Mlp / Cnn / MultiInput); ``n_envs`` copies of the
    env run in a Dummy or Subproc vector env; ``log_dir`` receives TensorBoard logs when tensorboard
    is installed (CSV otherwise). ``eval_freq`` > 0 evaluates per-stage success during training and
    keeps it in ``curve`` (points with ``env_steps``, ``success``, ``return`` and ``stage_<k>_success``,
    the learning curve of the report). ``vec_env``: ``"dummy"``, ``"subproc"`` or ``"batched"`` (one
    :class:`~stagegym.envs.vector.StageVectorEnv`; sparse/dense rewards only, see :func:`batched_vec_env`). The registered agents are the subclasses below, one per algorithm.
    """

    cost: ClassVar[int] = 2

    def __init__(
        self,
        algo: str = "ppo",
        *,
        n_envs: int = 1,
        vec_env: str = "dummy",
        eval_freq: int = 0,
        eval_episodes: int = 3,
        algo_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        algo = algo.lower()
        if algo not in ALGORITHMS:
            raise ValueError(f"unknown SB3 algorithm {algo!r}; choose from {ALGORITHMS}.")
        if vec_env not in VEC_ENVS:
            raise ValueError(f"vec_env must be one of {VEC_ENVS}, got {vec_env!r}.")
        self.name = algo  # the algorithm's name, also for the subclasses (which fix it)
        self.algo = algo
        self.n_envs = n_envs
        self.vec_env = vec_env
        self.eval_freq = eval_freq
        self.eval_episodes = eval_episodes
        self.algo_kwargs = dict(algo_kwargs or {})
        self.model = None

    def learn(self, make_env: EnvFactory, *, budget: Budget, seed: int, log_dir: Path | None = None) -> None:
        import stable_baselines3 as sb3
        from stable_baselines3.common.logger import configure
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        def monitored():
            return Monitor(make_env())

        if self.vec_env == "batched":
            venv = batched_vec_env(make_env, self.n_envs)
        else:
            vec_cls = SubprocVecEnv if self.vec_env == "subproc" and self.n_envs > 1 else DummyVecEnv
            venv = vec_cls([monitored] * self.n_envs)
        venv.seed(seed)
        cls = getattr(sb3, self.algo.upper())
        kwargs = dict(self.algo_kwargs)
        if self.algo == "ppo":
            kwargs.setdefault("n_steps", max(64, min(1024, budget.env_steps // (4 * self.n_envs))))
            kwargs.setdefault("batch_size", 64)
        self.model = cls(policy_for(venv.observation_space), venv, seed=seed, device="cpu", verbose=0, **kwargs)
        if log_dir is not None:
            formats = ["csv"]
            try:
                import tensorboard  # noqa: F401

                formats.append("tensorboard")
            except ImportError:
                pass
            self.model.set_logger(configure(str(Path(log_dir) / self.algo), formats))
        t0 = time.perf_counter()
        self.model.learn(budget.env_steps, callback=_callbacks(self, make_env, budget, seed))
        self.stats = {"train_steps": float(self.model.num_timesteps), "train_seconds": time.perf_counter() - t0}
        venv.close()

    def policy(self, env: gym.Env) -> Policy:
        if self.model is None:
            raise RuntimeError(f"{self.name}: call learn() before policy().")
        return SB3Policy(self.model)


class _OneAlgorithm(SB3Agent):
    """An :class:`SB3Agent` with the algorithm fixed by the class's ``name`` (what the agent registry names)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(self.name, **kwargs)


class PPOAgent(_OneAlgorithm):
    name = "ppo"
    doc = "Stable-Baselines3 PPO (on-policy, clipped policy gradient)"


class SACAgent(_OneAlgorithm):
    name = "sac"
    doc = "Stable-Baselines3 SAC (off-policy, maximum-entropy actor-critic)"


class TD3Agent(_OneAlgorithm):
    name = "td3"
    doc = "Stable-Baselines3 TD3 (off-policy, twin delayed deterministic policy gradient)"


class A2CAgent(_OneAlgorithm):
    name = "a2c"
    doc = "Stable-Baselines3 A2C (on-policy, synchronous advantage actor-critic)"


class DDPGAgent(_OneAlgorithm):
    name = "ddpg"
    doc = "Stable-Baselines3 DDPG (off-policy, deterministic policy gradient)"
