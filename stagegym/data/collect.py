"""Record demonstrations: expert episodes, and the negatives a learned reward must reject.

:func:`collect` writes them to an HDF5 file (``stagegym demos collect``); :func:`record_rollouts`
returns the same episodes as an in-memory :class:`~stagegym.data.Dataset`, for agents that record
their own demonstrations in ``learn`` (behaviour cloning, BCO, TCN, the latent model). Both use one
recorder, so an episode recorded either way holds the same arrays and labels for the same seed.

Negatives are episodes of the expert's mistake modes (the right motions without the outcome, or the
outcome reached the wrong way; each fails the stage it targets) and random-action trajectories. Each
episode is labelled with the ground truth the env reports (stage, is_success, stage events), which
the reward models use as classes and the evaluation as truth; the models never see it at run time.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from stagegym.contracts import EnvFactory
from stagegym.data.dataset import Dataset, DatasetMeta, DatasetWriter, Episode


@dataclass(frozen=True)
class CollectStats:
    """What :func:`collect` wrote and how long it took (wall-clock, for the docs' timing claims)."""

    path: Path
    episodes: int
    frames: int
    seconds: float
    kinds: dict[str, int]
    expert_failures: int

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


def negative_plan(mistakes: list[str], negatives: int, random_share: float | None = None) -> list[str]:
    """The kinds of ``negatives`` negative episodes: cycle through every mistake mode and ``random``.

    With ``random_share`` set, that fraction (rounded) are random trajectories and the rest cycle
    through the mistakes. Deterministic, so a dataset's composition follows from its arguments.
    """
    if negatives < 0:
        raise ValueError(f"negatives must be >= 0, got {negatives}")
    if random_share is None:
        cycle = [f"mistake:{m}" for m in mistakes] + ["random"]
        return [cycle[i % len(cycle)] for i in range(negatives)]
    if not 0.0 <= random_share <= 1.0:
        raise ValueError(f"random_share must be in [0, 1], got {random_share}")
    n_random = int(round(negatives * random_share)) if mistakes else negatives
    plan = [f"mistake:{mistakes[i % len(mistakes)]}" for i in range(negatives - n_random)] if mistakes else []
    return plan + ["random"] * n_random


def collect(
    env_id: str,
    episodes: int,
    negatives: int,
    out: str | Path | None,
    *,
    seed: int = 0,
    width: int = 64,
    height: int = 64,
    camera: str | None = None,
    noise: float = 0.05,
    mistake_noise: float = 0.0,
    random_share: float | None = None,
    successful_only: bool = True,
    max_tries: int | None = None,
    max_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    overwrite: bool = False,
    exclude_seeds: Sequence[Sequence[int]] | None = None,
    progress: bool = True,
    on_episode: Callable[[int, Episode], None] | None = None,
    format: str = "hdf5",
    minari_id: str | None = None,
    driver: Callable[[Any], Any] | None = None,
) -> CollectStats:
    """Record ``episodes`` expert episodes and ``negatives`` negative episodes of ``env_id`` to ``out`` (HDF5),
    or as a Minari dataset (``format="minari"``).

    Args:
        env_id: a registered id (``stagegym/PushBall-v0``).
        episodes: number of expert demonstrations to keep.
        negatives: number of negative episodes (mistake modes and random actions, see :func:`negative_plan`).
        out: the file to write (see :mod:`stagegym.data.dataset` for the layout); with ``format="minari"``
            the Minari datasets folder to write into (None: Minari's own, ``$MINARI_DATASETS_PATH``).
        seed: episode ``i`` (in recording order, retries included) is reset with ``seed + i``.
        width, height, camera: the observation camera's image (the env's ``width``/``height``/``camera``).
        noise: Gaussian action noise of the expert demonstrations (it widens the states seen).
        mistake_noise: the same for the mistake episodes.
        random_share: fraction of negatives that are random trajectories (None: cycle mistakes and random).
        successful_only: drop expert episodes that failed (noise can make them fail) and try the next seed,
            up to ``max_tries`` (default ``3 * episodes``) seeds.
        max_steps: cap the length of every episode (default: the env's time limit). Negative episodes
            never succeed, so they run to this cap: lowering it makes small datasets quicker to record.
        env_kwargs: further kwargs of ``gym.make`` (JSON-serialisable; stored in the file).
        overwrite: replace ``out`` if it exists.
        exclude_seeds: seed ranges ``[[lo, hi], ...]`` this collection must not use (a training set's,
            :func:`~stagegym.data.dataset.read_seed_ranges`): refused before anything is recorded if the
            seeds it may use (``seed`` up to one per planned episode plus ``max_tries`` retries) overlap.
        progress: show a progress bar.
        on_episode: called with ``(position, episode)`` after each episode is written and flushed.
        format: ``"hdf5"`` (one file) or ``"minari"`` (a folder Minari opens, :mod:`stagegym.data.minari_io`).
        minari_id: the Minari dataset id (default ``stagegym/<Task>/<expert|mixed>-v0``).
        driver: makes each demonstration's demonstrator from the unwrapped env instead of its scripted expert
            (``stagegym teleop``: a person at the keyboard); negatives still come from the scripted expert.
    """
    import stagegym  # noqa: F401  (registers the ids)

    if episodes < 0:
        raise ValueError(f"episodes must be >= 0, got {episodes}")
    if format not in ("hdf5", "minari"):
        raise ValueError(f"format must be 'hdf5' or 'minari', got {format!r}.")
    if format == "hdf5" and out is None:
        raise ValueError("an HDF5 collection needs an output file (--out DATA.h5).")
    kwargs = dict(env_kwargs or {})
    for key in ("obs_mode", "depth", "width", "height", "camera"):
        if key in kwargs:
            raise ValueError(f"env_kwargs must not set {key!r}: collect() chooses it (use its own argument).")
    kwargs.update(obs_mode="pixels+state", depth=True, width=int(width), height=int(height))
    if camera is not None:
        kwargs["camera"] = camera
    try:
        env = gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"cannot make {env_id!r} ({exc}); see `stagegym envs` for the registered ids.") from exc
    base = env.unwrapped
    task = base.task
    mistakes = sorted(base.Expert.MISTAKES) if hasattr(base, "Expert") else []
    plan = ["expert"] * episodes + negative_plan(mistakes, negatives, random_share)
    limit = env.spec.max_episode_steps if env.spec is not None and env.spec.max_episode_steps else task.max_episode_steps
    max_steps = int(min(limit, max_steps) if max_steps else limit)
    max_tries = max_tries if max_tries is not None else 3 * max(episodes, 1)
    last_seed = seed + len(plan) + (max_tries if successful_only else 0) - 1
    for lo, hi in exclude_seeds or ():
        if lo <= last_seed and seed <= hi:
            raise ValueError(
                f"seeds {seed}-{last_seed} (one per episode plus retries) overlap the excluded seeds {lo}-{hi}: held-out data "
                f"must not reuse training seeds; start at --seed {hi + 1} or above."
            )

    meta = DatasetMeta(
        env_id=task.env_id,
        env_kwargs=kwargs,
        camera=base.camera,
        width=base.width,
        height=base.height,
        stage_names=task.stage_names,
        code_version=f"stagegym {stagegym.__version__}",
    )
    t0 = time.perf_counter()
    frames = 0
    expert_failures = 0
    kinds: dict[str, int] = {}
    next_seed = seed
    if format == "minari":
        from stagegym.data.minari_io import MinariWriter, dataset_id, default_kind

        ident = minari_id or dataset_id(task.env_id, default_kind(plan))
        writer: Any = MinariWriter(meta, ident, root=out, observation_space=env.observation_space, action_space=env.action_space,
                                   overwrite=overwrite)  # fmt: skip
        out = writer.folder
    else:
        writer = DatasetWriter(out, meta, overwrite=overwrite)
    with writer, _Progress(progress, len(plan), env_id) as bar:
        position = 0
        for kind in plan:
            while True:
                ep_seed = next_seed
                next_seed += 1
                ep = _record(env, kind, ep_seed, position, noise if kind == "expert" else mistake_noise, max_steps,
                             driver=driver if kind == "expert" else None)  # fmt: skip
                if kind != "expert" or ep.success or not successful_only:
                    break
                expert_failures += 1
                if expert_failures >= max_tries:
                    raise RuntimeError(
                        f"{env_id}: the expert failed {expert_failures} episodes (noise={noise}); lower `noise`, "
                        "raise `max_tries` or pass successful_only=False."
                    )
            writer.write(ep)
            frames += ep.num_frames
            kinds[kind] = kinds.get(kind, 0) + 1
            if on_episode is not None:
                on_episode(position, ep)
            position += 1
            bar.advance(ep)
    env.close()
    return CollectStats(Path(out), len(plan), frames, time.perf_counter() - t0, kinds, expert_failures)


def record_rollouts(
    make_env: EnvFactory,
    episodes: int | Sequence[str],
    *,
    kind: str = "expert",
    seed: int = 0,
    noise: float = 0.0,
    pixels: bool = True,
    depth: bool = False,
    successful_only: bool = True,
    max_tries: int | None = None,
    max_steps: int | None = None,
    step_budget: int | None = None,
    driver: Callable[[Any], Any] | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> Dataset:
    """Record episodes of the env's scripted expert (or its mistakes, or random actions) in memory.

    Args:
        make_env: makes the env to record from (any obs mode; the agent's own factory does).
        episodes: how many episodes of ``kind``, or the kind of each episode in order
            (``["expert"] * 4 + ["random"] * 4``). Kinds: ``expert``, ``mistake:<mode>``, ``random``.
        seed: episode ``i`` (in recording order, retries included) is reset with ``seed + i``, as in
            :func:`collect`, so both give the same episode for the same seed.
        noise: Gaussian action noise of the expert and its mistakes.
        pixels: keep camera frames: the observation's, or the observation camera's
            (``env.unwrapped.camera_frame()``) when the env observes states only.
        depth: keep depth images (the env must be made with ``depth=True``).
        successful_only: drop failed expert episodes and try the next seed, up to ``max_tries``
            (default ``3 * episodes``) failures.
        max_steps: cap on each episode (default: the env's time limit).
        step_budget: stop once this many steps are recorded in all (the episode running then is cut,
            as a time limit would cut it): data collection counted against an agent's env-step budget.
        driver, on_episode: as for :func:`collect` (the expert episodes' demonstrator; called with
            ``(position, episode)`` for each episode kept).
    """
    import stagegym  # noqa: F401  (registers the ids)

    plan = [kind] * int(episodes) if isinstance(episodes, (int, np.integer)) else list(episodes)
    for k in plan:
        if k not in ("expert", "random") and not k.startswith("mistake:"):
            raise ValueError(f"unknown episode kind {k!r}; use 'expert', 'mistake:<mode>' or 'random'.")
    env = make_env()
    try:
        base = env.unwrapped
        task = base.task
        if depth and not getattr(base, "depth", False):
            raise ValueError("depth=True needs an env made with depth=True (and obs_mode 'pixels' or 'pixels+state').")
        limit = env.spec.max_episode_steps if env.spec is not None and env.spec.max_episode_steps else task.max_episode_steps
        cap = int(min(limit, max_steps) if max_steps else limit)
        experts = plan.count("expert")
        max_tries = max_tries if max_tries is not None else 3 * max(experts, 1)
        meta = DatasetMeta(
            env_id=task.env_id,
            env_kwargs=base.init_kwargs,
            camera=base.camera,
            width=base.width,
            height=base.height,
            stage_names=task.stage_names,
            code_version=f"stagegym {stagegym.__version__}",
        )
        out: list[Episode] = []
        failures = 0
        used = 0
        next_seed = seed
        for k in plan:
            while True:
                left = cap if step_budget is None else min(cap, step_budget - used)
                if left <= 0:
                    return Dataset.from_episodes(meta, out)
                ep = _record(env, k, next_seed, len(out), noise, left, pixels=pixels, depth=depth, driver=driver if k == "expert" else None)
                next_seed += 1
                used += ep.num_steps
                if k != "expert" or ep.success or not successful_only:
                    break
                failures += 1
                if failures >= max_tries:
                    raise RuntimeError(
                        f"{task.env_id}: the expert failed {failures} episodes (noise={noise}); lower `noise`, "
                        "raise `max_tries` or pass successful_only=False."
                    )
            out.append(ep)
            if on_episode is not None:
                on_episode(len(out) - 1, ep)
        return Dataset.from_episodes(meta, out)
    finally:
        env.close()


def _observation(obs: Any, base: Any, pixels: bool, depth: bool) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """``(pixels, depth, state)`` of one observation of any obs mode, each None when not kept/observed."""
    src = obs if isinstance(obs, dict) else ({"pixels": obs} if np.ndim(obs) == 3 else {"state": obs})
    image = None
    if pixels:
        image = src["pixels"] if "pixels" in src else base.camera_frame()
    return image, (src["depth"] if depth else None), src.get("state")


def _record(
    env: gym.Env, kind: str, seed: int, position: int, noise: float, max_steps: int, *, pixels: bool = True, depth: bool = True,
    driver: Callable[[Any], Any] | None = None,
) -> Episode:
    """One episode of ``kind``; ``driver(env)`` makes the demonstrator instead of the scripted expert (a person
    at the keyboard: ``stagegym teleop``), after the reset."""
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    if driver is not None:
        expert = driver(base)
        policy = expert.act
    elif kind == "random":
        rng = np.random.default_rng(seed)
        low, high = env.action_space.low, env.action_space.high
        policy = lambda _obs: rng.uniform(low, high).astype(np.float32)  # noqa: E731
    else:
        mistake = kind.split(":", 1)[1] if kind.startswith("mistake:") else None
        expert = base.expert(noise=noise, mistake=mistake, seed=seed)
        policy = expert.act
    cols: dict[str, list] = {k: [] for k in ("pixels", "depth", "state", "stage", "terminal", "stages_done", "potential")}
    steps: dict[str, list] = {k: [] for k in ("actions", "rewards", "terminations", "truncations", "stage_completed", "commands")}
    # a demonstrator with teleoperation levels (Cloth Fold's operator) says which level each action came from
    levels = None if kind == "random" and driver is None else getattr(expert, "level", None)

    def keep(o, inf) -> None:
        image, dep, state = _observation(o, base, pixels, depth)
        cols["pixels"].append(image)
        cols["depth"].append(dep)
        cols["state"].append(state)
        cols["stage"].append(inf["stage"])
        cols["terminal"].append(inf["is_success"])
        cols["stages_done"].append(inf["stages_done"])
        cols["potential"].append(base.potential)

    keep(obs, info)
    for _ in range(max_steps):
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        steps["actions"].append(action)
        steps["rewards"].append(reward)
        steps["terminations"].append(terminated)
        steps["truncations"].append(truncated)
        steps["stage_completed"].append(info["stage_completed"])
        if levels is not None:
            steps["commands"].append(expert.level)
        keep(obs, info)
        if terminated or truncated:
            break
    if not (steps["terminations"][-1] or steps["truncations"][-1]):
        steps["truncations"][-1] = True  # cut by max_steps: a truncation, as a TimeLimit would report
    return Episode(
        id=position,
        kind=kind,
        seed=seed,
        success=bool(info["is_success"]),
        noise=float(noise),
        pixels=_stack(cols["pixels"], np.uint8),
        depth=_stack(cols["depth"], np.float32),
        state=_stack(cols["state"], np.float32),
        actions=np.stack(steps["actions"]).astype(np.float32),
        rewards=np.asarray(steps["rewards"], dtype=np.float32),
        terminations=np.asarray(steps["terminations"], dtype=bool),
        truncations=np.asarray(steps["truncations"], dtype=bool),
        stage=np.asarray(cols["stage"], dtype=np.int64),
        terminal=np.asarray(cols["terminal"], dtype=bool),
        stage_completed=np.asarray(steps["stage_completed"], dtype=np.int64),
        stages_done=np.stack(cols["stages_done"]).astype(bool),
        potential=np.asarray(cols["potential"], dtype=np.float64),
        commands=np.asarray(steps["commands"], dtype=np.int64) if levels is not None else None,
    )


def _stack(parts: list, dtype: type) -> np.ndarray | None:
    return None if parts[0] is None else np.stack(parts).astype(dtype)


class _Progress:
    """A rich progress bar over episodes (frames and successes in the description), or nothing."""

    def __init__(self, enabled: bool, total: int, label: str) -> None:
        self.enabled = enabled
        self.total = total
        self.label = label
        self.frames = 0

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
            self._p.__enter__()
            self._task = self._p.add_task(f"{self.label}: episodes", total=self.total)
        return self

    def advance(self, ep: Episode) -> None:
        self.frames += ep.num_frames
        if self.enabled:
            self._p.update(self._task, advance=1, description=f"{self.label}: {ep.kind} ({self.frames} frames)")

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self._p.__exit__(*exc)
