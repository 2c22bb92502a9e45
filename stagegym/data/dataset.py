"""The on-disk demonstration format: one HDF5 file per dataset, one group per episode.

Layout (``FORMAT = "stagegym-demos"``, ``FORMAT_VERSION = 1``)::

    /                         attrs: format, format_version, env_id, env_kwargs (JSON), camera,
                                     width, height, stage_names (JSON), num_stages, code_version,
                                     created, num_episodes, total_steps, complete
    /episodes/<i>/            attrs: id, kind ("expert" | "mistake:<name>" | "random"), seed,
                                     success, total_steps, noise
        observations/pixels   (T+1, H, W, 3) uint8     camera image before each action (and the last)
        observations/depth    (T+1, H, W, 1) float32   metres, clipped at the env's max depth
        observations/state    (T+1, S) float32         the env's state observation
        actions               (T, A) float32
        rewards               (T,) float32             the env's own (sparse) reward
        terminations          (T,) bool
        truncations           (T,) bool
        infos/stage           (T+1,) int16             ground truth of each observation: stages done
        infos/terminal        (T+1,) bool              is_success at that observation
        infos/stage_completed (T,) int16               stage completed by each step, else -1
        infos/stages_done     (T+1, num_stages) bool
        infos/potential       (T+1,) float32           the simulator's potential Phi at that observation
                                                       (optional: files recorded before it lack it)
        infos/command         (T,) int8                the teleoperation level of each action, where the
                                                       demonstrator has levels (Cloth Fold: 0 automatic,
                                                       1 manual, 2 END); absent otherwise

Inside an episode group the names are Minari's (``observations`` with one dataset per key of a Dict
observation, ``actions``, ``rewards``, ``terminations``, ``truncations``, ``infos``), so a reader
written for Minari's HDF5 episodes reads ours with only the group path changed; stagegym does not
depend on minari. Observations are one longer than actions, as in Minari: ``observations[t]`` is what
the agent saw before ``actions[t]`` and ``infos/*[t]`` label that observation.

Each episode is written and flushed as soon as it ends, so a collection that is killed keeps every
episode finished before the kill (``complete`` stays False in that file).

The same :class:`Dataset` also lives in memory only (:meth:`Dataset.from_episodes`, made by
:func:`stagegym.data.record_rollouts`): the imitation baselines record the demonstrations they train
on in their ``learn`` call and read them through the same type as a file. Such episodes may lack
``pixels`` (a state-only recording); files always have them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "stagegym-demos"
FORMAT_VERSION = 1


def seed_ranges(seeds: Sequence[int]) -> list[list[int]]:
    """Sorted, merged inclusive ranges ``[[lo, hi], ...]`` of a set of seeds (what files record)."""
    out: list[list[int]] = []
    for s in sorted({int(x) for x in seeds}):
        if out and s == out[-1][1] + 1:
            out[-1][1] = s
        else:
            out.append([s, s])
    return out


class DatasetError(ValueError):
    """A demonstrations file that cannot be read, or not the one that was asked for."""


class DatasetMismatchError(DatasetError):
    """A valid dataset recorded for another env, camera or image size than expected."""


def _h5py():
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover - h5py is a dependency of the data extra
        raise ImportError("stagegym.data needs h5py: `pip install h5py`.") from exc
    return h5py


@dataclass(frozen=True)
class DatasetMeta:
    """What a dataset was recorded from; stored as the root attributes of the file."""

    env_id: str
    env_kwargs: dict[str, Any]
    camera: str
    width: int
    height: int
    stage_names: tuple[str, ...]
    code_version: str
    created: str = ""

    @property
    def num_stages(self) -> int:
        return len(self.stage_names)

    @property
    def size(self) -> tuple[int, int]:
        """Image size as ``(width, height)``."""
        return (self.width, self.height)

    def to_attrs(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "env_id": self.env_id,
            "env_kwargs": json.dumps(self.env_kwargs, sort_keys=True),
            "camera": self.camera,
            "width": int(self.width),
            "height": int(self.height),
            "stage_names": json.dumps(list(self.stage_names)),
            "num_stages": self.num_stages,
            "code_version": self.code_version,
            "created": self.created or time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }

    @classmethod
    def from_attrs(cls, attrs: Any, path: Path) -> DatasetMeta:
        fmt = _str(attrs.get("format", ""))
        if fmt != FORMAT:
            raise DatasetError(
                f"{path} is an HDF5 file but not a stagegym demonstrations file (root attribute "
                f"format={fmt!r}, expected {FORMAT!r}); make one with `stagegym demos collect`."
            )
        version = int(attrs.get("format_version", -1))
        if version > FORMAT_VERSION:
            raise DatasetError(
                f"{path} has format version {version}, newer than this stagegym reads ({FORMAT_VERSION}); upgrade stagegym."
            )
        try:
            return cls(
                env_id=_str(attrs["env_id"]),
                env_kwargs=json.loads(_str(attrs["env_kwargs"])),
                camera=_str(attrs["camera"]),
                width=int(attrs["width"]),
                height=int(attrs["height"]),
                stage_names=tuple(json.loads(_str(attrs["stage_names"]))),
                code_version=_str(attrs.get("code_version", "")),
                created=_str(attrs.get("created", "")),
            )
        except (KeyError, ValueError) as exc:
            raise DatasetError(f"{path}: root metadata is incomplete or corrupt ({exc!r}); re-collect the dataset.") from exc


def _str(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


@dataclass
class Episode:
    """One recorded episode; arrays as described in the module docstring (T steps, T+1 observations).

    ``pixels`` is None only for in-memory episodes recorded without images (``record_rollouts(pixels=False)``).
    """

    id: int
    kind: str
    seed: int
    success: bool
    pixels: np.ndarray | None
    depth: np.ndarray | None
    state: np.ndarray | None
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    stage: np.ndarray
    terminal: np.ndarray
    stage_completed: np.ndarray
    stages_done: np.ndarray
    noise: float = 0.0
    potential: np.ndarray | None = None
    #: the teleoperation level of each action (demonstrators with command levels only), else None
    commands: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = len(self.actions)
        per_obs = {"stage": self.stage, "terminal": self.terminal, "stages_done": self.stages_done}
        for name in ("pixels", "depth", "state", "potential"):
            if getattr(self, name) is not None:
                per_obs[name] = getattr(self, name)
        for name, arr in per_obs.items():
            if len(arr) != t + 1:
                raise DatasetError(f"episode {self.id}: {name} has {len(arr)} entries, expected {t + 1} (one per observation).")
        per_step = {"rewards": self.rewards, "terminations": self.terminations, "truncations": self.truncations, "stage_completed": self.stage_completed}
        if self.commands is not None:
            per_step["commands"] = self.commands
        for name, arr in per_step.items():
            if len(arr) != t:
                raise DatasetError(f"episode {self.id}: {name} has {len(arr)} entries, expected {t} (one per action).")

    @property
    def num_steps(self) -> int:
        return int(len(self.actions))

    @property
    def num_frames(self) -> int:
        return int(len(self.stage))

    @property
    def progress(self) -> np.ndarray:
        """``t / T`` of each observation, 0 at the reset frame and 1 at the last: the time axis a
        progress-indexed reward (TCN) compares episodes of different lengths on."""
        return np.arange(self.num_frames, dtype=np.float64) / max(self.num_steps, 1)

    @property
    def is_expert(self) -> bool:
        return self.kind == "expert"

    @property
    def within_stage_progress(self) -> np.ndarray:
        """Progress through the stage being worked on, per observation: 0 at the stage's first frame,
        rising linearly to its end; 1 once every stage is done. Stages never completed rise to the
        last frame (meaningful for successful episodes, whose stage ends are all known)."""
        ends = self.stage_ends
        out = np.ones(self.num_frames)
        start = 0
        for end in ends:
            stop = int(end) if end >= 0 else self.num_frames
            if stop > start:
                out[start:stop] = (np.arange(start, stop) - start) / (stop - start)
            start = max(start, stop)
        return out

    @property
    def stage_ends(self) -> np.ndarray:
        """Observation index at which each stage was first completed (-1 where it never was).

        ``stage_completed[t] == k`` means the step after observation ``t`` completed stage ``k``, so
        the first frame that shows stage ``k`` done is observation ``t + 1``.
        """
        n = self.stages_done.shape[1]
        ends = np.full(n, -1, dtype=np.int64)
        for t, k in enumerate(self.stage_completed):
            if k >= 0 and ends[k] < 0:
                ends[k] = t + 1
        return ends


@dataclass
class Frames:
    """Every observation of a selection of episodes, concatenated in episode order.

    ``obs`` maps observation keys (``pixels``, ``depth``, ``state``) to ``(N, ...)`` arrays;
    ``stage`` is the ground-truth stages-done count (0..num_stages), ``terminal`` is_success,
    ``episode`` the episode id and ``t`` the index within it.
    """

    obs: dict[str, np.ndarray]
    stage: np.ndarray
    terminal: np.ndarray
    episode: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return int(len(self.stage))

    def stage_class(self, num_stages: int) -> np.ndarray:
        """Stage being worked on, ``0..num_stages-1``: the frame after the last stage is done belongs to
        the last stage (completion itself is the terminal label), as in the paper's C = {0, 1, 2} + terminal."""
        return np.minimum(self.stage, num_stages - 1).astype(np.int64)


@dataclass
class Transitions:
    """The steps of a selection of episodes as ``(obs, action, next_obs)`` rows, in episode order.

    ``obs[i]`` is the state observation before ``actions[i]`` and ``next_obs[i]`` the one after;
    ``episode[i]`` is the episode id and ``t[i]`` the step within it: what behaviour cloning and
    inverse-dynamics models train on.
    """

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    episode: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return int(len(self.actions))


@dataclass
class Dataset:
    """Demonstrations: metadata and episodes, loaded from a file (:func:`load`) or recorded in memory
    (:meth:`from_episodes`)."""

    meta: DatasetMeta
    episodes: list[Episode]
    path: Path | None = None
    complete: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.episodes)

    @classmethod
    def from_episodes(cls, meta: DatasetMeta, episodes: Sequence[Episode]) -> Dataset:
        """A dataset held in memory only (``path`` None). Episode ids must be unique: frames are told
        apart by them (:meth:`frames`), so two episodes with one id would read as one."""
        ids = [ep.id for ep in episodes]
        if len(set(ids)) != len(ids):
            raise DatasetError(f"episode ids must be unique, got {ids}; number the episodes by position.")
        return cls(meta, list(episodes), None, True)

    def expert(self) -> Dataset:
        """The successful expert episodes only (what imitation and time-contrastive models learn from)."""
        return Dataset(self.meta, [ep for ep in self.episodes if ep.is_expert and ep.success], self.path, self.complete, self.extra)

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    def __getitem__(self, i: int) -> Episode:
        return self.episodes[i]

    @property
    def num_stages(self) -> int:
        return self.meta.num_stages

    @property
    def total_frames(self) -> int:
        return sum(ep.num_frames for ep in self.episodes)

    @property
    def seed_ranges(self) -> list[list[int]]:
        """The seeds its episodes were reset with, as merged inclusive ranges ``[[lo, hi], ...]``: what a
        model fitted on it records, so evaluation can refuse data that is not held out."""
        return seed_ranges([ep.seed for ep in self.episodes])

    def kinds(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for ep in self.episodes:
            out[ep.kind] = out.get(ep.kind, 0) + 1
        return out

    def select(self, ids: Sequence[int] | np.ndarray) -> Dataset:
        """The episodes with the given positions (not ids), same metadata: for cross-validation splits."""
        return Dataset(self.meta, [self.episodes[int(i)] for i in ids], self.path, self.complete, self.extra)

    def transitions(self) -> Transitions:
        """Every step of every episode as state transitions (the episodes need ``state``)."""
        if not self.episodes:
            raise DatasetError("the dataset has no episodes; record some with `record_rollouts` or `stagegym demos collect`.")
        if any(ep.state is None for ep in self.episodes):
            raise DatasetError(
                "transitions need state observations: record from an env with obs_mode 'state' or 'pixels+state', "
                "or load the file with load_state=True."
            )
        return Transitions(
            obs=np.concatenate([ep.state[:-1] for ep in self.episodes]).astype(np.float32),
            actions=np.concatenate([ep.actions for ep in self.episodes]).astype(np.float32),
            next_obs=np.concatenate([ep.state[1:] for ep in self.episodes]).astype(np.float32),
            episode=np.concatenate([np.full(ep.num_steps, ep.id, dtype=np.int64) for ep in self.episodes]),
            t=np.concatenate([np.arange(ep.num_steps, dtype=np.int64) for ep in self.episodes]),
        )

    def frames(self, keys: Sequence[str] = ("pixels", "depth")) -> Frames:
        """Concatenate the observations named in ``keys`` (those the episodes have) with their labels."""
        if not self.episodes:
            raise DatasetError("the dataset has no episodes; collect some with `stagegym demos collect`.")
        obs: dict[str, np.ndarray] = {}
        for key in keys:
            parts = [getattr(ep, key) for ep in self.episodes]
            if any(p is None for p in parts):
                continue
            obs[key] = np.concatenate(parts)
        return Frames(
            obs=obs,
            stage=np.concatenate([ep.stage for ep in self.episodes]).astype(np.int64),
            terminal=np.concatenate([ep.terminal for ep in self.episodes]).astype(bool),
            episode=np.concatenate([np.full(ep.num_frames, ep.id, dtype=np.int64) for ep in self.episodes]),
            t=np.concatenate([np.arange(ep.num_frames, dtype=np.int64) for ep in self.episodes]),
        )

    def summary(self) -> str:
        kinds = ", ".join(f"{k}: {n}" for k, n in sorted(self.kinds().items()))
        succ = sum(ep.success for ep in self.episodes)
        return (
            f"{self.meta.env_id} {self.meta.width}x{self.meta.height} camera={self.meta.camera}: "
            f"{len(self.episodes)} episodes ({kinds}), {self.total_frames} frames, {succ} successful"
            + ("" if self.complete else " [collection did not finish]")
        )


class DatasetWriter:
    """Append episodes to a new demonstrations file, flushing after each one."""

    def __init__(self, path: str | Path, meta: DatasetMeta, *, overwrite: bool = False, compression: str | None = "lzf") -> None:
        h5py = _h5py()
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite=True (CLI: --overwrite) or choose another --out.")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.meta = meta
        self.compression = compression
        self._file = h5py.File(self.path, "w")
        for key, value in meta.to_attrs().items():
            self._file.attrs[key] = value
        self._file.attrs["num_episodes"] = 0
        self._file.attrs["total_steps"] = 0
        self._file.attrs["complete"] = False
        self._file.create_group("episodes")
        self._file.flush()
        self.num_episodes = 0
        self.total_steps = 0

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(complete=exc_type is None)

    def write(self, ep: Episode) -> None:
        g = self._file["episodes"].create_group(str(self.num_episodes))
        g.attrs.update({"id": int(ep.id), "kind": ep.kind, "seed": int(ep.seed), "success": bool(ep.success),
                        "total_steps": ep.num_steps, "noise": float(ep.noise)})  # fmt: skip
        if ep.pixels is None:
            raise DatasetError(f"episode {ep.id} has no pixels; a file needs them: record with pixels=True.")
        obs = g.create_group("observations")
        self._image(obs, "pixels", ep.pixels.astype(np.uint8, copy=False))
        if ep.depth is not None:
            self._image(obs, "depth", ep.depth.astype(np.float32, copy=False))
        if ep.state is not None:
            obs.create_dataset("state", data=ep.state.astype(np.float32, copy=False))
        g.create_dataset("actions", data=ep.actions.astype(np.float32, copy=False))
        g.create_dataset("rewards", data=ep.rewards.astype(np.float32, copy=False))
        g.create_dataset("terminations", data=ep.terminations.astype(bool))
        g.create_dataset("truncations", data=ep.truncations.astype(bool))
        infos = g.create_group("infos")
        infos.create_dataset("stage", data=ep.stage.astype(np.int16))
        infos.create_dataset("terminal", data=ep.terminal.astype(bool))
        infos.create_dataset("stage_completed", data=ep.stage_completed.astype(np.int16))
        infos.create_dataset("stages_done", data=ep.stages_done.astype(bool))
        if ep.potential is not None:
            infos.create_dataset("potential", data=ep.potential.astype(np.float32))
        if ep.commands is not None:
            infos.create_dataset("command", data=ep.commands.astype(np.int8))
        self.num_episodes += 1
        self.total_steps += ep.num_steps
        self._file.attrs["num_episodes"] = self.num_episodes
        self._file.attrs["total_steps"] = self.total_steps
        self._file.flush()

    def _image(self, group, name: str, arr: np.ndarray) -> None:
        group.create_dataset(name, data=arr, chunks=(1, *arr.shape[1:]), compression=self.compression)

    def close(self, *, complete: bool = True) -> None:
        if self._file:
            self._file.attrs["complete"] = bool(complete)
            self._file.close()


def read_seed_ranges(path: str | Path) -> list[list[int]]:
    """The seed ranges of a demonstrations file's episodes from their attributes alone (no arrays read);
    a Minari dataset (folder or ``minari:<id>``) too."""
    from stagegym.data.minari_io import is_minari_source, read_minari_seed_ranges

    if is_minari_source(path):
        return read_minari_seed_ranges(path)
    ds = load(path, episodes=[], load_state=False)  # checks the file and its metadata
    del ds
    with _h5py().File(Path(path), "r") as f:
        return seed_ranges([int(g.attrs["seed"]) for g in f["episodes"].values()])


def load(
    path: str | Path,
    *,
    expect_env_id: str | None = None,
    expect_size: tuple[int, int] | None = None,
    expect_camera: str | None = None,
    episodes: Sequence[int] | None = None,
    load_state: bool = True,
) -> Dataset:
    """Read a demonstrations file written by :func:`stagegym.data.collect`, or a Minari dataset written by
    stagegym (its folder, or ``minari:<id>`` for one in Minari's datasets folder; see
    :mod:`stagegym.data.minari_io`): either way one :class:`Dataset`.

    ``expect_env_id``, ``expect_size`` (``(width, height)``) and ``expect_camera`` guard against
    training a reward on frames of another task or another resolution (a model fitted on those would
    run but score nonsense): a mismatch raises :class:`DatasetMismatchError` saying what to collect.
    ``episodes`` reads only the episodes at those positions.
    """
    from stagegym.data.minari_io import is_minari_source, load_minari

    if is_minari_source(path):
        return load_minari(path, expect_env_id=expect_env_id, expect_size=expect_size, expect_camera=expect_camera, episodes=episodes,
                           load_state=load_state)  # fmt: skip
    h5py = _h5py()
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"no dataset at {path}; make one with `stagegym demos collect ENV_ID --out {path}` (a Minari dataset: pass its "
            "folder, or minari:<id> for one in Minari's datasets folder)."
        )
    if path.is_dir():
        raise DatasetError(
            f"{path} is a folder but not a Minari dataset (no metadata.json in it or in its data/); pass an HDF5 file "
            "from `stagegym demos collect` or a Minari dataset folder."
        )
    if not h5py.is_hdf5(path):
        raise DatasetError(f"{path} is not an HDF5 file (truncated or another format); re-collect it with `stagegym demos collect`.")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"{path}: cannot open the HDF5 file ({exc}); it may be corrupt or still being written.") from exc
    with f:
        meta = DatasetMeta.from_attrs(f.attrs, path)
        check_expected(meta, path, expect_env_id, expect_size, expect_camera)
        if "episodes" not in f:
            raise DatasetError(f"{path}: no /episodes group; the file is not a complete stagegym dataset.")
        group = f["episodes"]
        names = sorted(group.keys(), key=int)
        if episodes is not None:
            try:
                names = [names[int(i)] for i in episodes]
            except IndexError as exc:
                raise DatasetError(f"{path} has {len(names)} episodes; asked for positions {list(episodes)}.") from exc
        eps = []
        for name in names:
            try:
                eps.append(_read_episode(group[name], load_state))
            except (KeyError, OSError) as exc:
                raise DatasetError(f"{path}: episode {name} is incomplete or corrupt ({exc}); re-collect the dataset.") from exc
        complete = bool(f.attrs.get("complete", False))
    return Dataset(meta, eps, path, complete)


def check_expected(meta: DatasetMeta, path: Path, env_id: str | None, size: tuple[int, int] | None, camera: str | None) -> None:
    """Refuse a dataset of another env, image size or camera than expected (:class:`DatasetMismatchError`, naming the fix)."""
    fix = "collect one with `stagegym demos collect {env} --width {w} --height {h}`"
    if env_id is not None and meta.env_id != env_id:
        w, h = size if size is not None else meta.size
        raise DatasetMismatchError(
            f"{path} was recorded on {meta.env_id}, but {env_id} was expected; " + fix.format(env=env_id, w=w, h=h) + "."
        )
    if size is not None and tuple(int(s) for s in size) != meta.size:
        raise DatasetMismatchError(
            f"{path} has {meta.width}x{meta.height} images, but {size[0]}x{size[1]} (width x height) was expected; "
            + fix.format(env=env_id or meta.env_id, w=size[0], h=size[1])
            + " or make the env with the dataset's width/height."
        )
    if camera is not None and meta.camera != camera:
        raise DatasetMismatchError(f"{path} was recorded from camera {meta.camera!r}, but {camera!r} was expected.")


def check_state_layout(ds: Dataset) -> None:
    """Refuse a dataset whose recorded states are not as wide as its env's state observation now is (one
    recorded by a release with another layout: the ABB arm had 24 own terms before the jaw target was added):
    a model reading the robot's leading terms would take a task term for one of them and score nonsense.
    Raises :class:`DatasetMismatchError` saying to record it again; does nothing for an env that does not
    say its width (:func:`stagegym.envs.registry.state_dim`) or a dataset loaded without states."""
    from stagegym.envs.registry import state_dim

    want = state_dim(ds.meta.env_id)
    if want is None:
        return
    for ep in ds.episodes:
        state = getattr(ep, "state", None)
        if state is not None and np.ndim(state) == 2 and state.shape[1] != want:
            where = ds.path if ds.path is not None else "this dataset"
            raise DatasetMismatchError(
                f"{where} has {state.shape[1]} state terms per step, but {ds.meta.env_id}'s state observation has {want} in this "
                f"stagegym: it was recorded with an older layout. Record it again (`stagegym demos collect {ds.meta.env_id}`)."
            )


def _read_episode(g, load_state: bool) -> Episode:
    obs = g["observations"]
    infos = g["infos"]
    return Episode(
        id=int(g.attrs["id"]),
        kind=_str(g.attrs["kind"]),
        seed=int(g.attrs["seed"]),
        success=bool(g.attrs["success"]),
        noise=float(g.attrs.get("noise", 0.0)),
        pixels=obs["pixels"][()],
        depth=obs["depth"][()] if "depth" in obs else None,
        state=obs["state"][()] if load_state and "state" in obs else None,
        actions=g["actions"][()],
        rewards=g["rewards"][()],
        terminations=g["terminations"][()],
        truncations=g["truncations"][()],
        stage=infos["stage"][()].astype(np.int64),
        terminal=infos["terminal"][()].astype(bool),
        stage_completed=infos["stage_completed"][()].astype(np.int64),
        stages_done=infos["stages_done"][()].astype(bool),
        potential=infos["potential"][()].astype(np.float64) if "potential" in infos else None,
        commands=infos["command"][()].astype(np.int64) if "command" in infos else None,
    )
