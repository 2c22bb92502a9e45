"""``stagegym rewards``: fit, evaluate and tabulate learned rewards on recorded demonstrations.

A typer sub-app; ``stagegym/cli.py`` mounts it with ``app.add_typer(rewards_app, name="rewards")``.

* ``fit NAME --data D.h5 --out M.zip [NAME's own flags]``: any reward plugin with a config, e.g.
  ``fit stage-terminal --feature hog --classifier svm --svm-c 3``; ``fit NAME --help`` lists them
* ``eval M.zip --data D.h5``: the paper's protocol (2-fold cross-validation repeated 5 times, split by
  episode) with the model's settings, confusion matrices, the saved model's own accuracy on D, and a
  PNG of predicted stage and cumulative reward against time.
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


def _load_data(path: Path, **expect: Any):
    from stagegym.data import DatasetError, load

    try:
        return load(path, load_state=False, **expect)
    except (FileNotFoundError, DatasetError) as exc:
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
    data: Path | None = typer.Option(None, "--data", "-d", help="Demonstrations (`stagegym demos collect`)."),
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
    model_path: Path = typer.Argument(..., metavar="MODEL", help="A model written by `stagegym rewards fit`."),
    data: Path = typer.Option(..., "--data", "-d", help="Demonstrations of the same env and image size."),
    folds: int = typer.Option(2, help="Cross-validation folds."),
    repeats: int = typer.Option(5, help="Repeats of the k-fold split."),
    seed: int = typer.Option(0, help="Seed of the splits."),
    plot: Path | None = typer.Option(None, help="PNG of stage and cumulative reward against time (default: MODEL with .png)."),
    json_out: Path | None = typer.Option(None, "--json", help="Write the numbers as JSON here."),
    threads: int | None = typer.Option(None, help="torch CPU threads."),
) -> None:
    """Stage and terminal accuracy with the paper's protocol (k-fold CV repeated, split by episode)."""
    from stagegym.wrappers.stage_terminal import ModelFileError, StageTerminalModel, cross_validate, plot_traces

    _torch_threads(threads)
    try:
        model = StageTerminalModel.load(model_path)
    except (FileNotFoundError, ModelFileError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    ds = _load_data(data, expect_env_id=model.meta["env_id"], expect_size=(model.meta["width"], model.meta["height"]))
    names = list(ds.meta.stage_names)
    # the saved model itself on this data (the training accuracy when DATA is what it was fitted on)
    fr = ds.frames(keys=model.obs_keys)
    pred = model.predict_frames(fr.obs, fr.episode)
    direct_stage = float((pred["p_stage"].argmax(1) == fr.stage_class(ds.num_stages)).mean())
    direct_term = float(((pred["p_terminal"] >= 0.5) == fr.terminal).mean())
    t0 = time.perf_counter()
    rep = cross_validate(ds, model.config, folds=folds, repeats=repeats, seed=seed)
    seconds = time.perf_counter() - t0
    cfg = model.config
    console.print(f"[bold]{model_path}[/]: {cfg.feature} + {cfg.classifier} (terminal {cfg.terminal}) on {ds.summary()}")
    table = Table(title=f"{folds}-fold cross-validation x {repeats} (split by episode), {seconds:.0f} s")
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
    console.print(f"saved model on all of {data.name}: stage accuracy {_pct(direct_stage)} %, terminal accuracy {_pct(direct_term)} %")
    console.print(_confusion_table("stage confusion (test folds summed)", rep.stage_confusion, names))
    console.print(_confusion_table("terminal confusion (test folds summed)", rep.terminal_confusion, ["not done", "done"]))
    plot = plot if plot is not None else model_path.with_suffix(".png")
    plot_traces(rep, plot, title=f"{ds.meta.env_id}: {cfg.feature} + {cfg.classifier}")
    console.print(f"plot: {plot}")
    if json_out is not None:
        doc = {"model": str(model_path), "data": str(data), "config": cfg.to_json(), "cv": rep.summary(),
               "saved_model_on_data": {"stage_acc": direct_stage, "terminal_acc": direct_term}}  # fmt: skip
        json_out.write_text(json.dumps(doc, indent=1))


@app.command("table")
def table_cmd(
    data: Path = typer.Option(..., "--data", "-d", help="Demonstrations (`stagegym demos collect`)."),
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
