"""Minari datasets in and out: the same episodes as a ``stagegym demos collect`` file, in the folder layout
Minari opens (``minari.load_dataset``, ``MinariDataset.iterate_episodes``, ``recover_environment``).

A Minari dataset is a folder ``<root>/<dataset id>/data/`` holding ``main_data.hdf5`` (one group per
episode) and ``metadata.json`` (spaces, env spec, ids). ``<root>`` is Minari's datasets folder
(``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``) unless another is given. Ids are
``stagegym/<Task>/<kind>-v0`` (``stagegym/PushBall/mixed-v0``): namespace ``stagegym/<Task>``,
``kind`` ``expert`` when every episode is an expert demonstration, ``mixed`` when negatives are in it.

What goes where (converted here, at the boundary: in memory there is one dataset type,
:class:`~stagegym.data.Dataset`):

* observations: the Dict of the recording env (``pixels`` uint8, ``depth`` float32, ``state`` float32),
  stored lossless (``jpeg_encoding=False``: a reward fitted on JPEG artefacts would score other pixels);
* ``actions``, ``rewards``, ``terminations``, ``truncations`` as recorded;
* ``infos``: the env's own ground-truth keys, one entry per observation (Minari's convention: the reset's
  info first): ``stage``, ``stages_done``, ``is_success``, ``stage_completed`` (-1 at the reset) and
  ``potential`` (the simulator's Phi);
* episode attributes: ``seed`` (Minari's), ``kind``, ``success``, ``noise``;
* ``metadata.json``: the env spec with the recording kwargs (so ``recover_environment()`` rebuilds the
  env that made the observations), and under ``"stagegym"`` the root attributes of the HDF5 format
  (:meth:`~stagegym.data.DatasetMeta.to_attrs`) plus ``complete``.

Minari is optional (``pip install 'stagegym[minari]'``); it is imported only here. Writing uses Minari's
own storage class with episode buffers built from arrays, so Minari's ``DataCollector`` (which needs jax)
is never involved.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from stagegym.data.dataset import Dataset, DatasetError, DatasetMeta, Episode, check_expected

#: prefix that names a dataset by its Minari id instead of a path (``minari:stagegym/PushBall/expert-v0``)
ID_PREFIX = "minari:"
INSTALL_HINT = "pip install 'stagegym[minari]' (or: pip install 'minari[hdf5]')"


def _minari() -> Any:
    try:
        import minari
    except ImportError as exc:
        raise ImportError(f"Minari datasets need the minari package: {INSTALL_HINT}.") from exc
    return minari


def dataset_id(env_id: str, kind: str) -> str:
    """The Minari id of a stagegym dataset: ``stagegym/PushBall-v0`` + ``expert`` -> ``stagegym/PushBall/expert-v0``."""
    task = env_id.split("/")[-1].rsplit("-v", 1)[0]
    return f"stagegym/{task}/{kind}-v0"


def default_kind(kinds: Sequence[str]) -> str:
    """``expert`` when every episode is an expert demonstration, else ``mixed``."""
    return "expert" if kinds and all(k == "expert" for k in kinds) else "mixed"


def datasets_root(root: str | Path | None = None) -> Path:
    """The folder Minari keeps datasets in: ``root`` if given, else Minari's own (``$MINARI_DATASETS_PATH``)."""
    if root is not None:
        return Path(root)
    from minari.storage import get_dataset_path

    _minari()
    return Path(get_dataset_path())


def is_minari_source(source: str | Path) -> bool:
    """Whether ``source`` names a Minari dataset: ``minari:<id>``, or a folder with Minari's ``metadata.json``."""
    text = str(source)
    if text.startswith(ID_PREFIX):
        return True
    path = Path(source)
    return path.is_dir() and ((path / "metadata.json").is_file() or (path / "data" / "metadata.json").is_file())


def data_folder(source: str | Path) -> Path:
    """The ``data/`` folder of a Minari dataset given as ``minari:<id>`` or as a folder (with or without ``data``)."""
    text = str(source)
    if text.startswith(ID_PREFIX):
        ident = text[len(ID_PREFIX) :]
        folder = datasets_root() / ident / "data"
        if not folder.is_dir():
            raise FileNotFoundError(
                f"no Minari dataset {ident!r} in {datasets_root()} ($MINARI_DATASETS_PATH); write one with "
                f"`stagegym demos collect ENV --format minari` or `stagegym demos export DATA.h5`, or pass its folder."
            )
        return folder
    path = Path(source)
    return path / "data" if (path / "data" / "metadata.json").is_file() else path


# ---------------------------------------------------------------------- writing
class MinariWriter:
    """Append episodes to a new Minari dataset, one storage update per episode (as :class:`DatasetWriter`
    flushes each one: a killed collection keeps every finished episode, ``complete`` stays False).

    ``root`` is the datasets folder (default Minari's); the dataset goes to ``root/<ident>/data``.
    ``observation_space`` and ``action_space`` are the recording env's (``gym.make(meta.env_id,
    **meta.env_kwargs)`` builds it when they are not given).
    """

    def __init__(
        self,
        meta: DatasetMeta,
        ident: str,
        *,
        root: str | Path | None = None,
        observation_space: Any = None,
        action_space: Any = None,
        overwrite: bool = False,
        description: str = "",
    ) -> None:
        minari = _minari()
        import gymnasium as gym
        from minari.dataset.minari_dataset import parse_dataset_id
        from minari.dataset.minari_storage import MinariStorage

        import stagegym  # noqa: F401 - registers the ids the env spec names

        try:
            parse_dataset_id(ident)
        except ValueError as exc:
            raise ValueError(f"{exc}; stagegym ids look like {dataset_id(meta.env_id, 'expert')!r}.") from None
        self.meta, self.ident = meta, ident
        self.folder = datasets_root(root) / ident
        if self.folder.exists():
            if not overwrite:
                raise FileExistsError(f"a Minari dataset {ident!r} exists at {self.folder}; pass --overwrite or choose another --minari-id.")
            shutil.rmtree(self.folder)
        registered = gym.spec(meta.env_id)
        # the recording kwargs, so recover_environment() makes the env that made the observations; no vector
        # entry point (a callable object: EnvSpec.to_json refuses it, and gym.make does not use it)
        spec = dataclasses.replace(registered, kwargs={**registered.kwargs, **meta.env_kwargs}, vector_entry_point=None)
        if observation_space is None or action_space is None:
            env = gym.make(spec)
            observation_space, action_space = env.observation_space, env.action_space
            env.close()
        self.observation_space, self.action_space = observation_space, action_space
        (self.folder / "data").mkdir(parents=True)
        self._storage = MinariStorage.new(
            self.folder / "data", observation_space=observation_space, action_space=action_space, env_spec=spec, data_format="hdf5",
            jpeg_encoding=False,
        )  # fmt: skip
        self._storage.update_metadata(
            {
                "dataset_id": ident,
                "minari_version": minari.__version__,
                "algorithm_name": "stagegym scripted expert (expert, mistake modes, random actions)",
                "author": {"stagegym"},
                "author_email": {"https://github.com/stagegym/stagegym/issues"},
                "code_permalink": "https://github.com/stagegym/stagegym",
                "description": description or f"{meta.env_id}: stagegym demonstrations with ground-truth stage labels in infos.",
                "requirements": [f"stagegym=={stagegym.__version__}"],
                "stagegym": {**meta.to_attrs(), "complete": False},
            }
        )
        self.num_episodes = 0
        self.total_steps = 0

    def __enter__(self) -> MinariWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(complete=exc_type is None)

    def write(self, ep: Episode) -> None:
        """Append one episode (its observations must cover the dataset's observation space)."""
        from minari.data_collector.episode_buffer import EpisodeBuffer

        keys = list(getattr(self.observation_space, "spaces", {}))
        observations: dict[str, np.ndarray] = {}
        for key in keys:
            arr = getattr(ep, key, None)
            if arr is None:
                raise DatasetError(
                    f"episode {ep.id} has no {key!r} observations, which the env of this Minari dataset observes ({keys}); "
                    "record it with the dataset's env kwargs (`stagegym demos collect` records them all)."
                )
            observations[key] = np.asarray(arr, dtype=self.observation_space[key].dtype)
        completed = np.concatenate([[-1], ep.stage_completed]).astype(np.int64)
        infos = {
            "stage": ep.stage.astype(np.int64),
            "stages_done": ep.stages_done.astype(bool),
            "is_success": ep.terminal.astype(bool),
            "stage_completed": completed,
        }
        if ep.potential is not None:
            infos["potential"] = ep.potential.astype(np.float64)
        if ep.commands is not None:  # per observation in Minari's infos: -1 at the reset, as stage_completed
            infos["command"] = np.concatenate([[-1], ep.commands]).astype(np.int64)
        buffer = EpisodeBuffer(
            id=self.num_episodes, seed=int(ep.seed), observations=observations, actions=ep.actions.astype(np.float32),
            rewards=ep.rewards.astype(np.float64).tolist(), terminations=ep.terminations.astype(bool).tolist(),
            truncations=ep.truncations.astype(bool).tolist(), infos=infos,
        )  # fmt: skip
        self._storage.update_episodes([buffer])
        self._storage.update_episode_metadata(
            [{"kind": ep.kind, "success": bool(ep.success), "noise": float(ep.noise), "stagegym_id": int(ep.id)}], [self.num_episodes]
        )
        self.num_episodes += 1
        self.total_steps += ep.num_steps

    def close(self, *, complete: bool = True) -> None:
        self._storage.update_metadata({"stagegym": {**self.meta.to_attrs(), "complete": bool(complete)}})


def export(dataset: Dataset, ident: str | None = None, *, root: str | Path | None = None, overwrite: bool = False) -> Path:
    """Write ``dataset`` (from an HDF5 file or memory) as a Minari dataset; return its folder.

    ``ident`` defaults to :func:`dataset_id` of its env and :func:`default_kind` of its episodes."""
    ident = ident or dataset_id(dataset.meta.env_id, default_kind([ep.kind for ep in dataset.episodes]))
    writer = MinariWriter(dataset.meta, ident, root=root, overwrite=overwrite)
    try:
        for ep in dataset.episodes:
            writer.write(ep)
    except BaseException:
        writer.close(complete=False)
        raise
    writer.close(complete=dataset.complete)  # an unfinished collection stays marked unfinished
    return writer.folder


# ---------------------------------------------------------------------- reading
def _stagegym_meta(metadata: dict[str, Any], where: Path) -> tuple[DatasetMeta, bool]:
    attrs = metadata.get("stagegym")
    if not isinstance(attrs, dict):
        raise DatasetError(
            f"{where} is a Minari dataset but was not written by stagegym (no 'stagegym' entry in metadata.json): it lacks the "
            "stage labels rewards are fitted on. Record one with `stagegym demos collect ENV --format minari`."
        )
    return DatasetMeta.from_attrs(attrs, where), bool(attrs.get("complete", False))


def load_minari(
    source: str | Path,
    *,
    expect_env_id: str | None = None,
    expect_size: tuple[int, int] | None = None,
    expect_camera: str | None = None,
    episodes: Sequence[int] | None = None,
    load_state: bool = True,
) -> Dataset:
    """Read a Minari dataset written by stagegym (``minari:<id>`` or its folder) into a :class:`Dataset`,
    through Minari's own reader; the ``expect_*`` guards are :func:`stagegym.data.load`'s."""
    _minari()
    from minari import MinariDataset

    folder = data_folder(source)
    try:
        mds = MinariDataset(folder)
    except (ValueError, KeyError, OSError, AssertionError) as exc:
        raise DatasetError(f"{folder}: Minari cannot open it ({exc!r}); re-export it with `stagegym demos export`.") from exc
    meta, complete = _stagegym_meta(mds.storage.metadata, folder)
    check_expected(meta, folder, expect_env_id, expect_size, expect_camera)
    indices = list(range(mds.total_episodes)) if episodes is None else [int(i) for i in episodes]
    if any(i < 0 or i >= mds.total_episodes for i in indices):
        raise DatasetError(f"{folder} has {mds.total_episodes} episodes; asked for positions {indices}.")
    attrs = list(mds.storage.get_episode_metadata(indices))
    out = []
    for data, ep_attrs in zip(mds.iterate_episodes(indices), attrs):
        out.append(_episode(data, ep_attrs, load_state, folder))
    ds = Dataset(meta, out, folder.parent if folder.name == "data" else folder, complete)
    ds.extra["minari_id"] = mds.id
    return ds


def _episode(data: Any, attrs: dict[str, Any], load_state: bool, where: Path) -> Episode:
    obs, infos = data.observations, data.infos or {}
    missing = [k for k in ("stage", "stages_done", "is_success", "stage_completed") if k not in infos]
    if not isinstance(obs, dict) or "pixels" not in obs or missing:
        raise DatasetError(f"{where}: episode {data.id} lacks {missing or ['pixels']}; re-export the dataset with `stagegym demos export`.")
    return Episode(
        id=int(attrs.get("stagegym_id", data.id)),
        kind=str(attrs.get("kind", "expert")),
        seed=int(attrs.get("seed", -1)),
        success=bool(attrs.get("success", bool(infos["is_success"][-1]))),
        noise=float(attrs.get("noise", 0.0)),
        pixels=np.asarray(obs["pixels"], dtype=np.uint8),
        depth=np.asarray(obs["depth"], dtype=np.float32) if "depth" in obs else None,
        state=np.asarray(obs["state"], dtype=np.float32) if load_state and "state" in obs else None,
        actions=np.asarray(data.actions, dtype=np.float32),
        rewards=np.asarray(data.rewards, dtype=np.float32),
        terminations=np.asarray(data.terminations, dtype=bool),
        truncations=np.asarray(data.truncations, dtype=bool),
        stage=np.asarray(infos["stage"], dtype=np.int64),
        terminal=np.asarray(infos["is_success"], dtype=bool),
        stage_completed=np.asarray(infos["stage_completed"], dtype=np.int64)[1:],
        stages_done=np.asarray(infos["stages_done"], dtype=bool),
        potential=np.asarray(infos["potential"], dtype=np.float64) if "potential" in infos else None,
        commands=np.asarray(infos["command"], dtype=np.int64)[1:] if "command" in infos else None,
    )


def read_minari_seed_ranges(source: str | Path) -> list[list[int]]:
    """Seed ranges of a stagegym Minari dataset's episodes from their attributes (no arrays read)."""
    _minari()
    from minari import MinariDataset

    from stagegym.data.dataset import seed_ranges

    folder = data_folder(source)
    mds = MinariDataset(folder)
    _stagegym_meta(mds.storage.metadata, folder)
    return seed_ranges([int(a["seed"]) for a in mds.storage.get_episode_metadata(range(mds.total_episodes))])


__all__ = [
    "ID_PREFIX", "INSTALL_HINT", "MinariWriter", "data_folder", "dataset_id", "datasets_root", "default_kind", "export",
    "is_minari_source", "load_minari", "read_minari_seed_ranges",
]  # fmt: skip
