"""Expert demonstrations in memory, for the imitation baselines (BC, BCO, TCN).

The scripted expert of each env plays episodes; every step keeps the observation before the action,
the action, and the ground-truth stage, so the baselines can be trained without touching disk.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from stagegym.contracts import EnvFactory


@dataclass
class Demos:
    """Transitions of several episodes, concatenated.

    ``obs[i]`` is the state observation before ``actions[i]``, ``next_obs[i]`` the one after;
    ``episode[i]`` the episode index and ``t[i]`` the step in it; ``progress[i] = t / (length - 1)``
    in [0, 1]; ``stage[i]`` the ground-truth stage after the step (evaluation only); ``pixels[i]``
    the camera image before the action when collected with ``pixels=True``.
    """

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    episode: np.ndarray
    t: np.ndarray
    progress: np.ndarray
    stage: np.ndarray
    success: np.ndarray  # per episode
    pixels: np.ndarray | None = None

    @property
    def num_episodes(self) -> int:
        return int(self.success.shape[0])

    def __len__(self) -> int:
        return int(self.obs.shape[0])


def collect_expert_demos(
    make_env: EnvFactory,
    episodes: int,
    *,
    seed: int = 0,
    noise: float = 0.1,
    pixels: bool = False,
    successful_only: bool = True,
    max_tries: int | None = None,
) -> Demos:
    """Play the env's scripted expert for ``episodes`` episodes (seeds ``seed, seed+1, ...``).

    ``noise`` perturbs the expert's actions (and so widens the states a cloned policy sees);
    ``pixels=True`` needs an env made with ``obs_mode="pixels+state"`` and stores its images.
    ``successful_only`` skips failed episodes (up to ``max_tries`` seeds in all).
    """
    env = make_env()
    max_tries = max_tries if max_tries is not None else 3 * episodes
    cols: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "episode", "t", "progress", "stage", "pixels")}
    success: list[bool] = []
    tries = 0
    while len(success) < episodes and tries < max_tries:
        obs, info = env.reset(seed=seed + tries)
        expert = env.unwrapped.expert(noise=noise, seed=seed + tries)
        tries += 1
        ep: dict[str, list] = {k: [] for k in cols}
        while True:
            state, image = _split(obs, pixels)
            action = expert.act(obs)
            obs, _, terminated, truncated, info = env.step(action)
            ep["obs"].append(state)
            ep["actions"].append(action)
            ep["next_obs"].append(_split(obs, pixels)[0])
            ep["stage"].append(info["stage"])
            if pixels:
                ep["pixels"].append(image)
            if terminated or truncated:
                break
        if successful_only and not info["is_success"]:
            continue
        n = len(ep["obs"])
        ep["episode"] = [len(success)] * n
        ep["t"] = list(range(n))
        ep["progress"] = list(np.arange(n) / max(n - 1, 1))
        for k in cols:
            cols[k].extend(ep[k])
        success.append(bool(info["is_success"]))
    env.close()
    if len(success) < episodes:
        raise RuntimeError(f"the expert succeeded in only {len(success)} of {tries} episodes; lower `noise` or allow more tries.")
    return Demos(
        obs=np.asarray(cols["obs"], dtype=np.float32),
        actions=np.asarray(cols["actions"], dtype=np.float32),
        next_obs=np.asarray(cols["next_obs"], dtype=np.float32),
        episode=np.asarray(cols["episode"], dtype=np.int64),
        t=np.asarray(cols["t"], dtype=np.int64),
        progress=np.asarray(cols["progress"], dtype=np.float32),
        stage=np.asarray(cols["stage"], dtype=np.int64),
        success=np.asarray(success),
        pixels=np.asarray(cols["pixels"], dtype=np.uint8) if pixels else None,
    )


def _split(obs, pixels: bool) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(obs, dict):
        return np.asarray(obs["state"]), (np.asarray(obs["pixels"]) if pixels else None)
    if pixels:
        raise ValueError("pixels=True needs an env made with obs_mode='pixels+state'.")
    return np.asarray(obs), None


def state_env_factory(env_id: str, **kwargs) -> EnvFactory:
    """A picklable factory of a state-observation env (for subprocess vector envs)."""
    return _Factory(env_id, kwargs)


@dataclass
class _Factory:
    env_id: str
    kwargs: dict

    def __call__(self) -> gym.Env:
        import stagegym  # noqa: F401  (registers the ids in a fresh subprocess)

        return gym.make(self.env_id, **self.kwargs)
