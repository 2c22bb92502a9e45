"""``stagegym rewards``: fit, evaluate and tabulate learned rewards on recorded demonstrations.

A typer sub-app; ``stagegym/cli.py`` mounts it with ``app.add_typer(rewards_app, name="rewards")``.

* ``fit NAME --data D.h5 --out M.zip [NAME's own flags]``: any reward plugin with a config, e.g.
  ``fit stage-terminal --feature hog --classifier svm --svm-c 3``; ``fit NAME --help`` lists them
* ``eval M.zip --data HELDOUT.h5``: held-out reward quality of any plugin's model (stage accuracy and
  confusion, VOC, AUROC of returns expert vs each failure, Kendall tau over a policy ladder, EPIC; see
  :mod:`stagegym.wrappers.quality`), refusing data from the training seeds; ``--cv`` adds the paper's
  protocol (2-fold cross-validation repeated 5 times, split by episode) on D; a PNG of the potential.
* ``table --data D.h5``: feature x classifier accuracies in the layout of the paper's Table 2 (markdown).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import click
import numpy as np
import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Fit and evaluate rewards learned from demonstrations.")
console = Console()


def _torch_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(int(threads))


def _load_data(path: str | Path, **expect: Any):
    """One :class:`~stagegym.data.Dataset` from an HDF5 file or a Minari dataset; a bad one is a usage error naming the fix."""
    from stagegym.data import DatasetError, load

    try:
        return load(path, **expect)
    except (FileNotFoundError, DatasetError, ImportError) as exc:
        raise typer.BadParameter(str(exc)) from exc


def _feature_kwargs(feature: str, tcn_steps: int | None, cnn_size: int | None) -> dict[str, Any]:
    if feature == "tcn" and tcn_steps is not None:
        return {"steps": tcn_steps}
    if feature == "cnn" and cnn_size is not None:
        return {"input_size": cnn_size}
    return {}


@app.command("fit", context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []})
def fit_cmd(
    ctx: typer.Context,
    name: str = typer.Argument(..., metavar="NAME", help="Reward plugin to fit (e.g. stage-terminal, tcn); its options follow as flags."),
    data: str | None = typer.Option(None, "--data", "-d", help="Demonstrations (`stagegym demos collect`): HDF5 file, Minari dataset folder or minari:<id>."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Model file to write."),
    threads: int | None = typer.Option(None, help="torch CPU threads."),
) -> None:
    """Fit reward plugin NAME on a dataset and save it; `stagegym rewards fit NAME --help` lists NAME's options.

    Every field of the plugin's config dataclass is a flag (e.g. `--feature hog --classifier svm --svm-c 3`).
    """
    from stagegym.config_flags import parse_dataclass_args
    from stagegym.wrappers.base import load_reward_plugin

    try:
        plugin = load_reward_plugin(name)
    except KeyError as exc:
        raise typer.BadParameter(str(exc.args[0])) from exc
    if plugin.model is None or plugin.config is None:
        fittable = []
        for other in _plugins():
            try:
                if load_reward_plugin(other).config is not None:
                    fittable.append(other)
            except (KeyError, ImportError):
                continue
        raise typer.BadParameter(f"the {name!r} reward is not fitted from data; rewards with a model to fit: {', '.join(fittable)}.")
    try:
        options = parse_dataclass_args(plugin.config, ctx.args, f"stagegym rewards fit {name}")
    except click.ClickException as exc:
        console.print(f"[red]error:[/] {exc.format_message()}")
        raise typer.Exit(2) from exc
    if options is None:  # --help
        return
    if data is None or out is None:
        raise typer.BadParameter("give the demonstrations with --data DATA.h5 and the model file to write with --out MODEL.zip.")
    _torch_threads(threads)
    ds = _load_data(data)
    try:
        cfg = plugin.config(**options)
    except (ValueError, KeyError, TypeError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    t0 = time.perf_counter()
    model = plugin.model(cfg).fit(ds)
    model.save(out)
    console.print(f"fitted {name} ({', '.join(f'{k}={v}' for k, v in options.items()) or 'defaults'}) on {ds.summary()} in "
                  f"{time.perf_counter() - t0:.1f} s; wrote {out}")  # fmt: skip


def _plugins() -> list[str]:
    from stagegym.wrappers.base import available_rewards

    return list(available_rewards())


def _pct(x: float) -> str:
    return "n/a" if np.isnan(x) else f"{100 * x:.1f}"


def _confusion_table(title: str, matrix: np.ndarray, names: list[str]) -> Table:
    table = Table(title=title)
    table.add_column("true \\ predicted")
    for n in names:
        table.add_column(n, justify="right")
    for name, row in zip(names, matrix):
        table.add_row(name, *(str(int(v)) for v in row))
    return table


@app.command("eval")
def eval_cmd(
    model_path: Path = typer.Argument(..., metavar="MODEL", help="A model written by `stagegym rewards fit` (any plugin)."),
    data: str = typer.Option(..., "--data", "-d", help="Held-out demonstrations (HDF5 file, Minari folder or minari:<id>): same env and image, seeds the model was not fitted on."),
    ladder_noise: str = typer.Option(",".join(f"{x:g}" for x in (0.3, 1.0, 3.0)), help="Action noise of the extra expert rungs of the policy ladder (comma list; '' for none)."),
    ladder_episodes: int = typer.Option(3, help="Episodes per extra rung."),
    allow_overlap: bool = typer.Option(False, "--allow-overlap", help="Evaluate even if DATA shares seeds with the training data (the numbers are then in-sample)."),
    cv: bool = typer.Option(False, "--cv", help="Also run the paper's protocol on DATA (stage-terminal: k-fold CV repeated, split by episode)."),
    folds: int = typer.Option(2, help="--cv: folds."),
    repeats: int = typer.Option(5, help="--cv: repeats of the k-fold split."),
    seed: int = typer.Option(0, help="--cv: seed of the splits."),
    plot: Path | None = typer.Option(None, help="PNG of the potential against time by episode kind (default: MODEL with .png)."),
    curves: Path | None = typer.Option(None, help="PNG grid: reward and predicted stage vs true stage, one column per episode kind (default: MODEL with .curves.png)."),
    markdown: Path | None = typer.Option(None, "--markdown", help="Write the report as markdown here."),
    json_out: Path | None = typer.Option(None, "--json", help="Write the numbers as JSON here."),
    threads: int | None = typer.Option(None, help="torch CPU threads."),
) -> None:
    """Held-out reward quality: stage accuracy, VOC, AUROC of returns (expert vs each failure), Kendall tau
    over a policy ladder, EPIC distance to the simulator's progress (see `stagegym.wrappers.quality`)."""
    from rich.markdown import Markdown

    from stagegym.wrappers.base import load_model_file
    from stagegym.wrappers.quality import SeedOverlapError, check_heldout, evaluate, noisy_expert_episodes, plot_potentials
    from stagegym.wrappers.quality_plots import plot_episode_grid

    _torch_threads(threads)
    try:
        name, model = load_model_file(model_path)
    except (FileNotFoundError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    need = model.env_kwargs()
    size = (need["width"], need["height"]) if "width" in need and "height" in need else None
    ds = _load_data(data, expect_env_id=model.env_id, expect_size=size)
    train = model.train_seeds
    try:
        check_heldout(train, ds)
    except SeedOverlapError as exc:
        if not allow_overlap:
            raise typer.BadParameter(str(exc)) from exc
        console.print(f"[yellow]warning:[/] {exc} (--allow-overlap: the numbers below are in-sample)")
        train = None
    try:
        noises = [float(x) for x in ladder_noise.split(",") if x.strip()]
    except ValueError as exc:
        raise typer.BadParameter(f"--ladder-noise must be a comma list of numbers, got {ladder_noise!r}") from exc
    t0 = time.perf_counter()
    extra = noisy_expert_episodes(ds, noises, ladder_episodes, avoid=model.train_seeds) if noises and ladder_episodes > 0 else []
    rep = evaluate(model, ds, extra=extra, train_seeds=train)
    title = f"{name} ({model_path.name}) on {Path(data).name}: {ds.summary()}, {time.perf_counter() - t0:.0f} s"
    text = rep.markdown(title)
    console.print(Markdown(text))
    plot = plot if plot is not None else model_path.with_suffix(".png")
    plot_potentials(rep, plot, title=f"{ds.meta.env_id}: {name} potential on held-out episodes")
    curves = curves if curves is not None else model_path.with_suffix(".curves.png")
    plot_episode_grid(rep.examples, ds.meta.stage_names, curves,
                      title=f"{ds.meta.env_id}: {name} reward and stage estimate on held-out episodes, one per kind")  # fmt: skip
    console.print(f"plots: {plot}, {curves}")
    doc: dict[str, Any] = {"model": str(model_path), "plugin": name, "data": str(data), "heldout": rep.summary()}
    if cv:
        doc["cv"] = _paper_protocol(model, ds, folds, repeats, seed, data)
    if markdown is not None:
        markdown.parent.mkdir(parents=True, exist_ok=True)
        markdown.write_text(text)
    if json_out is not None:
        json_out.write_text(json.dumps(doc, indent=1))


def _paper_protocol(model: Any, ds: Any, folds: int, repeats: int, seed: int, data: str) -> dict[str, Any]:
    """The stage-terminal paper's protocol on ``ds`` (k-fold CV by episode, repeated), printed; its summary."""
    from stagegym.wrappers.stage_terminal import StageTerminalModel, cross_validate

    if not isinstance(model, StageTerminalModel):
        console.print(f"[yellow]--cv:[/] the paper's protocol is defined for stage-terminal models, not {type(model).__name__}; skipped.")
        return {}
    names = list(ds.meta.stage_names)
    t0 = time.perf_counter()
    rep = cross_validate(ds, model.config, folds=folds, repeats=repeats, seed=seed)
    cfg = model.config
    table = Table(title=f"{Path(data).name}: {folds}-fold cross-validation x {repeats} (split by episode), {time.perf_counter() - t0:.0f} s")
    for col in ("metric", "mean [%]", "std [%]"):
        table.add_column(col, justify="right" if col != "metric" else "left")
    labels = {
        "stage_acc": "stage accuracy (test, per frame)",
        "stage_acc_smoothed": f"stage accuracy, smoothed (window {cfg.smoothing if cfg.smoothing > 1 else 5})",
        "stage_acc_monotone": f"stage accuracy, monotone (hysteresis {cfg.hysteresis})",
        "stage_acc_train": "stage accuracy (train)",
        "terminal_acc": "terminal accuracy",
        "terminal_bacc": "terminal balanced accuracy",
        "episode_success_acc": "episode success detected",
    }
    for metric, label in labels.items():
        table.add_row(label, _pct(rep.mean(metric)), _pct(rep.std(metric)))
    console.print(table)
    console.print(_confusion_table("stage confusion (test folds summed)", rep.stage_confusion, names))
    console.print(_confusion_table("terminal confusion (test folds summed)", rep.terminal_confusion, ["not done", "done"]))
    return rep.summary()


@app.command("table")
def table_cmd(
    data: str = typer.Option(..., "--data", "-d", help="Demonstrations (`stagegym demos collect`): HDF5 file, Minari dataset folder or minari:<id>."),
    features: str = typer.Option("hog,cnn,tcn,depth", help="Comma-separated features."),
    classifiers: str = typer.Option("knn,svm,rf", help="Comma-separated classifiers."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Write the markdown here (also printed)."),
    folds: int = typer.Option(2),
    repeats: int = typer.Option(5),
    seed: int = typer.Option(0),
    tcn_steps: int | None = typer.Option(None, help="TCN training steps per fold."),
    cnn_size: int | None = typer.Option(None, help="CNN input size (default 112)."),
    threads: int | None = typer.Option(None, help="torch CPU threads."),
) -> None:
    """Feature x classifier table of stage and terminal accuracy (the paper's Table 2 layout)."""
    from stagegym.wrappers.features import available_features
    from stagegym.wrappers.stage_terminal import CLASSIFIERS, paper_table

    _torch_threads(threads)
    feats = [f.strip() for f in features.split(",") if f.strip()]
    clfs = [c.strip() for c in classifiers.split(",") if c.strip()]
    known = available_features()
    bad = [f for f in feats if f not in known] + [c for c in clfs if c not in CLASSIFIERS]
    if bad:
        raise typer.BadParameter(f"unknown {bad}; features: {known}, classifiers: {list(CLASSIFIERS)}.")
    ds = _load_data(data)
    kwargs = {f: _feature_kwargs(f, tcn_steps, cnn_size) for f in feats}
    t0 = time.perf_counter()
    md, _ = paper_table(ds, feats, clfs, folds=folds, repeats=repeats, seed=seed, feature_kwargs=kwargs)
    console.print(md, markup=False, highlight=False)
    console.print(f"({time.perf_counter() - t0:.0f} s)")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(md)
