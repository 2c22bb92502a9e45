"""One run of the grid, in whatever process executes it: build its env, train the agent, evaluate it
against the env's ground truth, and return the record.

What a run measures:

* per-stage and overall success over ``episodes`` evaluation episodes, from the env's ground truth
  (``info["stages_done"]``, ``info["is_success"]``), each episode on its own unseen seed;
* mean return of the reward the agent trained with (the plugin's reward);
* (the quality of a learned reward itself is judged on held-out demonstrations before the grid runs,
  :mod:`stagegym.bench.learned`, not from an agent's own evaluation episodes);
* evaluation env steps/s, training and evaluation wall time, the agent's own ``stats`` and its
  learning ``curve`` if it keeps one.

The functions here are what pool and Ray workers import (by reference), so they live in a module
with no side effects on import.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym.bench.config import RunSpec
from stagegym.bench.methods import short_env
from stagegym.bench.provenance import code_version, host_info
from stagegym.bench.rollout_video import RolloutRecorder, video_stem
from stagegym.bench.store import SCHEMA
from stagegym.contracts import Obs, Policy, as_policy


# ---------------------------------------------------------------------- the run's env
def merge_env_kwargs(env_kwargs: Mapping[str, Any], required: Mapping[str, Any], *, reward: str) -> dict[str, Any]:
    """The grid's ``env_kwargs`` plus those the reward needs (``required``, from its plugin).

    A kwarg set on both sides must agree: a learned reward fitted on 64x64 pixels cannot score an env
    that renders 128x128, and silently letting either side win would give a run that means nothing.
    """
    merged = dict(env_kwargs)
    for key, value in required.items():
        if key in merged and merged[key] != value:
            raise ValueError(
                f"env kwarg {key!r} conflicts: the grid's env_kwargs set {merged[key]!r}, but reward {reward!r} "
                f"(with its reward_kwargs) needs {value!r}. Drop {key!r} from env_kwargs (the bench adds what "
                "the reward needs) or point the reward at a model made for that setting."
            )
        merged[key] = value
    return merged


def run_env_kwargs(env_kwargs: Mapping[str, Any], reward: str, reward_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The ``gym.make`` kwargs of a run: the grid's, merged with what the reward plugin declares it needs
    (e.g. obs mode and image size read from a model file), so grid files need not repeat them."""
    from stagegym.wrappers.base import load_reward_plugin

    required = load_reward_plugin(reward).required_env_kwargs(**reward_kwargs)
    return merge_env_kwargs(env_kwargs, required, reward=reward)


class RunEnvFactory:
    """Makes the run's env with its reward plugin applied. A class, not a lambda, so that agents can
    pickle it into subprocess vector envs; it imports stagegym itself for fresh interpreters.

    ``env_kwargs`` are the final ``gym.make`` kwargs (see :func:`run_env_kwargs`)."""

    def __init__(
        self, env_id: str, reward: str, env_kwargs: dict[str, Any] | None = None, reward_kwargs: dict[str, Any] | None = None
    ) -> None:
        self.env_id, self.reward, self.env_kwargs = env_id, reward, dict(env_kwargs or {})
        self.reward_kwargs = dict(reward_kwargs or {})

    def __call__(self) -> gym.Env:
        import stagegym  # noqa: F401 - registers the ids
        from stagegym.wrappers.base import make_reward

        return make_reward(self.reward, gym.make(self.env_id, **self.env_kwargs), **self.reward_kwargs)


# ---------------------------------------------------------------------- evaluation
def evaluate(
    env: gym.Env, policy: Policy | Callable[[Obs], np.ndarray], seeds: list[int], *, recorder: RolloutRecorder | None = None
) -> dict[str, Any]:
    """Play one episode per seed; return the run's metrics and per-episode details.

    ``policy.reset()`` is called after every ``env.reset``, so policies with episodic memory (a
    scripted expert, a planner's warm start) never guess where an episode begins. A ``recorder`` sees
    the first episode (frames, rewards, stages) for the report's video; its rendering time is not
    counted in ``eval_steps_per_s``."""
    policy = as_policy(policy)
    n_stages = env.unwrapped.task.num_stages
    episodes: list[dict[str, Any]] = []
    steps = 0
    render_s = 0.0
    t0 = time.perf_counter()
    for i, s in enumerate(seeds):
        obs, info = env.reset(seed=int(s))
        policy.reset()
        watch = recorder if i == 0 else None
        if watch is not None:
            t_render = time.perf_counter()
            watch.reset(env, info)
            render_s += time.perf_counter() - t_render
        rewards: list[float] = []
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            rewards.append(float(reward))
            if watch is not None:
                t_render = time.perf_counter()
                watch.step(env, float(reward), info)
                render_s += time.perf_counter() - t_render
            if terminated or truncated:
                break
        steps += len(rewards)
        r = np.asarray(rewards)
        episodes.append(
            {
                "seed": int(s),
                "return": float(r.sum()),
                "length": len(rewards),
                "stages_done": [bool(x) for x in np.asarray(info["stages_done"])],
                "success": bool(info["is_success"]),
                "final_potential": float(info["potential"]),
                "sim_unstable": bool(info.get("sim_unstable", False)),
            }
        )
    seconds = time.perf_counter() - t0 - render_s
    done = np.array([e["stages_done"] for e in episodes], dtype=bool).reshape(len(episodes), n_stages)
    stage_success = done.mean(axis=0)
    returns = np.array([e["return"] for e in episodes])
    metrics = {
        "success": float(np.mean([e["success"] for e in episodes])),
        "stage_success": stage_success.tolist(),
        # BODA's "S.R.": the mean of the per-stage success rates
        "stage_mean": float(stage_success.mean()),
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "mean_length": float(np.mean([e["length"] for e in episodes])),
        "eval_steps": int(steps),
        "eval_seconds": seconds,
        "eval_steps_per_s": steps / seconds if seconds > 0 else None,
        "unstable_episodes": int(sum(e["sim_unstable"] for e in episodes)),
    }
    return {"metrics": metrics, "episodes": episodes}


# ---------------------------------------------------------------------- one run
def _base_record(spec: RunSpec, config: dict[str, Any], backend: str) -> dict[str, Any]:
    return {
        "schema": SCHEMA,
        "key": spec.key,
        "run_id": spec.run_id,
        "run": spec.key_dict(),
        "config": config,
        "version": code_version(),
        "host": host_info(backend),
    }


def execute_run(spec: RunSpec, *, log_root: str | None = None, config: dict[str, Any] | None = None, backend: str = "local") -> dict[str, Any]:
    """Train and evaluate one run; return its record (``status`` 'ok' or 'error', never raises for a
    failing agent, so one broken method does not stop the grid)."""
    from stagegym.bench.agents import make_agent
    from stagegym.contracts import Budget

    started = time.time()
    t0 = time.perf_counter()
    record = _base_record(spec, config or {}, backend)
    train_s = eval_s = 0.0
    log_dir: Path | None = None
    try:
        import stagegym  # noqa: F401 - fresh worker interpreters need the ids registered

        env_kwargs = run_env_kwargs(spec.env_kwargs, spec.reward, spec.reward_kwargs)
        record["env_kwargs"] = env_kwargs  # what gym.make got: the grid's plus the reward's
        make_env = RunEnvFactory(spec.env, spec.reward, env_kwargs, spec.reward_kwargs)
        agent = make_agent(spec.agent, **spec.agent_kwargs)
        log_dir = Path(log_root) / spec.run_id if log_root else None
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
        budget = Budget(
            env_steps=spec.env_steps, planner_iterations=spec.planner_iterations, wall_time_s=spec.wall_time_s, extras=spec.budget_extras
        )
        t_train = time.perf_counter()
        agent.learn(make_env, budget=budget, seed=spec.seed, log_dir=log_dir)
        train_s = time.perf_counter() - t_train
        env = make_env()
        recorder = RolloutRecorder() if spec.video_dir else None
        try:
            record["stages"] = [s.name for s in env.unwrapped.task.stages]
            t_eval = time.perf_counter()
            result = evaluate(env, agent.policy(env), spec.eval_seeds(), recorder=recorder)
            eval_s = time.perf_counter() - t_eval
        finally:
            env.close()
        if recorder is not None:
            record["rollout"] = _write_video(recorder, spec, result["episodes"][0])
        record.update(status="ok", metrics=result["metrics"], episodes=result["episodes"])
        record["agent_stats"] = dict(agent.stats)
        if agent.curve:
            record["curve"] = list(agent.curve)
    except Exception as exc:  # noqa: BLE001 - recorded, and retried by --resume
        record.update(status="error", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    if log_dir is not None and log_dir.is_dir() and not any(log_dir.iterdir()):
        log_dir.rmdir()  # the agent logged nothing: leave no empty folder behind
    elif log_dir is not None:
        record["log_dir"] = str(log_dir)
    record["timing"] = {
        "train_s": train_s,
        "eval_s": eval_s,
        "total_s": time.perf_counter() - t0,
        "started": iso_time(started),
        "finished": iso_time(time.time()),
    }
    return record


def _write_video(recorder: RolloutRecorder, spec: RunSpec, episode: dict[str, Any]) -> dict[str, Any]:
    """The run's first evaluation episode as MP4 + GIF (see :mod:`stagegym.bench.rollout_video`); a video
    that cannot be written is noted in the record, never a failed run."""
    learned = spec.reward not in ("sparse", "dense")
    title = (f"{short_env(spec.env)}: {spec.agent} on {spec.reward} reward, seed {spec.seed}, eval episode {episode['seed']}: "
             f"{'success' if episode['success'] else 'failure'}")  # fmt: skip
    t0 = time.perf_counter()
    try:
        out = recorder.write(spec.video_dir, video_stem(spec.env, spec.reward, spec.agent), title=title,
                             reward_label=f"{'learned' if learned else 'env'} reward ({spec.reward})")  # fmt: skip
    except Exception as exc:  # noqa: BLE001 - e.g. no ffmpeg: the run's numbers still count
        return {"error": f"{type(exc).__name__}: {exc}"}
    finally:
        recorder.close()
    return {**out, "episode_seed": int(episode["seed"]), "seconds": time.perf_counter() - t0}


def error_record(spec: RunSpec, exc: BaseException, config: dict[str, Any], backend: str) -> dict[str, Any]:
    """A record for a run whose worker died (:func:`execute_run` itself never raises)."""
    return {
        **_base_record(spec, config, backend),
        "status": "error",
        "error": f"worker failed: {type(exc).__name__}: {exc}",
        "timing": {"finished": iso_time(time.time())},
    }


def iso_time(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t))


__all__ = ["RunEnvFactory", "error_record", "evaluate", "execute_run", "merge_env_kwargs", "run_env_kwargs"]
