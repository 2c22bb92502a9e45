"""Learned rewards in the grid: collect demonstrations, fit each learned reward, judge it on held-out
seeds, and hand the model file to the runs, all cached by content hash.

For every env of the grid and every reward of it whose plugin fits a model from data (``stage-terminal``,
``tcn``, a third party's) and has no ``model_path`` in ``reward_kwargs``, :func:`prepare` makes:

* ``demos-<Env>-<h>.h5``: ``demos`` expert + ``negatives`` negative episodes from ``train_seed`` up,
  ``h`` hashing what defines them (env, counts, seed, image, stagegym version);
* ``heldout-<Env>-<h>.h5``: the held-out set, from ``heldout_seed`` up, refused if it shares a seed
  with the training set;
* ``<reward>-<Env>-<h>.zip``: the model, ``h`` hashing the training file's bytes, the plugin and its
  config (the plugin's defaults, or the grid's ``[reward_kwargs.<reward>.fit]`` table), so new data or
  another config makes another model and an unchanged one is reused;
* ``<reward>-<Env>-<h>.quality.json``: :func:`stagegym.wrappers.quality.evaluate` of it on the held-out
  set plus a ladder of noisier experts (hashing model and held-out bytes), and ``....quality.png`` beside
  it: the reward and stage estimate vs the true stage on one held-out episode of each kind (the figure
  the report shows under the quality table).

Files are written under a temporary name and renamed when complete, so a killed preparation leaves
no half file that a later run would trust. A second run of the same grid finds everything and only
reads. The model path joins the run's ``reward_kwargs`` (and so its resume key).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: defaults of the demonstrations a learned reward of the grid is fitted on and judged with
TRAIN_SEED = 0
HELDOUT_SEED = 100_000
LADDER_NOISE = (0.3, 1.0)


@dataclass
class LearnedReward:
    """One prepared (env, reward): its model file and held-out quality."""

    env: str
    reward: str
    model_path: Path
    quality: dict[str, Any]
    seconds: dict[str, float] = field(default_factory=dict)
    #: the held-out curves figure (:func:`stagegym.wrappers.quality_plots.plot_episode_grid`), if drawn
    figure: Path | None = None


def fittable(reward: str) -> bool:
    """Whether the reward plugin ``reward`` fits a model from demonstrations."""
    from stagegym.wrappers.base import load_reward_plugin

    try:
        plugin = load_reward_plugin(reward)
    except (KeyError, ImportError):
        return False
    return plugin.model is not None and plugin.config is not None


def needs_preparing(cfg: Any) -> list[tuple[str, str]]:
    """The (env, reward) pairs of ``cfg`` whose learned reward the bench must fit (no model_path given)."""
    return [(env, r) for env in cfg.env for r in cfg.reward if fittable(r) and "model_path" not in cfg.reward_kwargs.get(r, {})]


def _digest(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, Path):
            with p.open("rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _atomic(path: Path, make: Callable[[Path], None]) -> Path:
    """``make(tmp)`` then rename to ``path``: ``path`` exists only once complete."""
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        make(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _demos(env: str, kind: str, n: int, m: int, seed: int, cache: Path, image: dict[str, Any], exclude: list[list[int]] | None) -> Path:
    import stagegym
    from stagegym.data import collect

    from stagegym.envs.registry import state_dim

    # the state layout too: a release that adds a state term must not reuse demos recorded with the old one
    key = _digest({"env": env, "n": n, "m": m, "seed": seed, "image": image, "version": stagegym.__version__, "state_dim": state_dim(env)})
    path = cache / f"{kind}-{env.split('/')[-1].removesuffix('-v0')}-{key}.h5"
    return _atomic(path, lambda tmp: collect(env, n, m, tmp, seed=seed, exclude_seeds=exclude, progress=False, overwrite=True, **image))


def prepare(
    cfg: Any,
    *,
    cache: Path,
    demos: int = 20,
    negatives: int = 10,
    heldout_demos: int = 8,
    heldout_negatives: int = 8,
    ladder_episodes: int = 2,
    log: Callable[[str], None] = print,
) -> dict[tuple[str, str], LearnedReward]:
    """Fit and judge every learned reward ``cfg`` needs (see the module docstring); cached under ``cache``."""
    from stagegym.data import load, read_seed_ranges
    from stagegym.wrappers.base import load_reward_plugin
    from stagegym.wrappers.quality import evaluate, noisy_expert_episodes
    from stagegym.wrappers.quality_plots import plot_episode_grid

    out: dict[tuple[str, str], LearnedReward] = {}
    pairs = needs_preparing(cfg)
    image = {k: cfg.env_kwargs[k] for k in ("width", "height", "camera") if k in cfg.env_kwargs}
    for env, reward in pairs:
        t0 = time.perf_counter()
        train = _demos(env, "demos", demos, negatives, TRAIN_SEED, cache, image, None)
        held = _demos(env, "heldout", heldout_demos, heldout_negatives, HELDOUT_SEED, cache, image, read_seed_ranges(train))
        t1 = time.perf_counter()
        plugin = load_reward_plugin(reward)
        try:
            config = plugin.config(**cfg.reward_kwargs.get(reward, {}).get("fit", {}))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"reward_kwargs[{reward!r}].fit: {exc}") from exc
        short = env.split("/")[-1].removesuffix("-v0")
        model_path = cache / f"{reward}-{short}-{_digest(train, reward, config)}.zip"
        fitted_now = not model_path.exists()
        _atomic(model_path, lambda tmp: plugin.model(config).fit(load(train)).save(tmp))
        t2 = time.perf_counter()
        qdigest = _digest(model_path, held)
        qpath = model_path.with_suffix(f".{qdigest}.quality.json")
        figure = model_path.with_suffix(f".{qdigest}.quality.png")
        if qpath.exists() and figure.exists():
            quality = json.loads(qpath.read_text())
        else:
            model = plugin.model.load(model_path)
            ds = load(held)
            extra = noisy_expert_episodes(ds, LADDER_NOISE, ladder_episodes, avoid=model.train_seeds) if ladder_episodes else []
            rep = evaluate(model, ds, extra=extra, train_seeds=model.train_seeds)
            quality = rep.summary()
            title = f"{short}: {reward} reward and stage estimate on held-out seeds, one episode per kind"
            _atomic(figure, lambda tmp: plot_episode_grid(rep.examples, ds.meta.stage_names, tmp, title=title))
            _atomic(qpath, lambda tmp: tmp.write_text(json.dumps(quality)))
        secs = {"demos_s": t1 - t0, "fit_s": t2 - t1, "quality_s": time.perf_counter() - t2}
        log(f"{reward} on {short}: {'fitted' if fitted_now else 'cached'} {model_path.name}; held-out stage accuracy "
            f"{quality['stage_accuracy']:.2f}, VOC {quality['voc']:.2f}, expert above all {quality['expert_above_all']} "
            f"({sum(secs.values()):.0f} s)")  # fmt: skip
        out[(env, reward)] = LearnedReward(env, reward, model_path, quality, secs, figure)
    return out


def quality_rows(prepared: dict[tuple[str, str], LearnedReward]) -> tuple[list[str], list[list[str]]]:
    """The held-out reward-quality table of the prepared rewards (the report's first table)."""

    def f(x: Any, pct: bool = False) -> str:
        if x is None or (isinstance(x, float) and x != x):
            return "n/a"
        return f"{100 * x:.1f}" if pct else f"{x:.2f}"

    header = ["Env", "Reward", "Stage acc %", "VOC", "AUROC", "Expert > all", "Kendall", "Kendall Φ", "EPIC", "Episodes"]
    rows = []
    for (env, reward), p in prepared.items():
        q = p.quality
        above = {True: "yes", False: "no", None: "n/a"}[q.get("expert_above_all")]
        rows.append([env.split("/")[-1].removesuffix("-v0"), reward, f(q["stage_accuracy"], True), f(q["voc"]), f(q["auroc_min"]), above,
                     f(q["kendall"]), f(q.get("kendall_potential")), f(q["epic"]), str(q["episodes"])])  # fmt: skip
    return header, rows


def write_quality(prepared: dict[tuple[str, str], LearnedReward], path: Path) -> None:
    """``reward_quality.json`` beside the results: what the report shows first. Entries of earlier invocations
    for other (env, reward) pairs are kept, as the results file keeps their runs (a grid run one env at a time
    reports them all); a pair prepared now replaces its old entry."""
    merged = {**read_quality(path), **prepared}
    doc = [{"env": p.env, "reward": p.reward, "model_path": str(p.model_path), "seconds": p.seconds, "quality": p.quality,
            "figure": str(p.figure) if p.figure else None} for p in merged.values()]  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1))


def read_quality(path: Path) -> dict[tuple[str, str], LearnedReward]:
    """The prepared rewards recorded by :func:`write_quality` (empty if there is no such file)."""
    if not path.exists():
        return {}
    out = {}
    for d in json.loads(path.read_text()):
        fig = d.get("figure")
        out[(d["env"], d["reward"])] = LearnedReward(d["env"], d["reward"], Path(d["model_path"]), d["quality"], d.get("seconds", {}),
                                                     Path(fig) if fig else None)  # fmt: skip
    return out


__all__ = ["LearnedReward", "fittable", "needs_preparing", "prepare", "quality_rows", "read_quality", "write_quality"]
