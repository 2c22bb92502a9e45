"""``stagegym demos``: record demonstrations (HDF5 or Minari), export HDF5 to Minari, inspect them,
extract instruction images.

A typer sub-app; ``stagegym/cli.py`` mounts it with ``app.add_typer(demos_app, name="demos")``.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Record and inspect demonstrations (HDF5).")
console = Console()


def resolve_env_id(env_id: str) -> str:
    """Accept ``stagegym/Tetris-v0``, ``Tetris-v0`` or ``Tetris``; a clear error otherwise."""
    import stagegym

    try:
        return stagegym.resolve_env_id(env_id)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


@app.command("collect")
def collect_cmd(
    env_id: str = typer.Argument(..., help="Env id, e.g. stagegym/PushBall-v0 (or PushBall)."),
    episodes: int = typer.Option(10, "--episodes", "-n", help="Expert demonstrations (successful ones are kept)."),
    negatives: int = typer.Option(5, "--negatives", "-m", help="Negative episodes: the expert's mistake modes and random actions, in turn."),
    out: Path | None = typer.Option(None, "--out", "-o", help="HDF5 file to write; with --format minari the Minari datasets folder (default: Minari's, $MINARI_DATASETS_PATH)."),
    seed: int = typer.Option(0, help="Episode i is reset with seed + i."),
    width: int = typer.Option(64, help="Camera image width."),
    height: int = typer.Option(64, help="Camera image height."),
    camera: str | None = typer.Option(None, help="Observation camera (default: the task's first)."),
    noise: float = typer.Option(0.05, help="Std of the Gaussian noise on expert actions."),
    random_share: float | None = typer.Option(None, help="Fraction of negatives that are random trajectories (default: cycle)."),
    max_steps: int | None = typer.Option(None, help="Cap on episode length (negatives run to it; default: the env's limit)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace OUT if it exists."),
    disjoint_from: list[Path] = typer.Option([], "--disjoint-from", help="Refuse to reuse any seed of these datasets (held-out data: pass the training set)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    format: str = typer.Option("hdf5", "--format", help="'hdf5' (one file) or 'minari' (a dataset minari.load_dataset opens)."),
    minari_id: str | None = typer.Option(None, "--minari-id", help="--format minari: dataset id (default stagegym/<Task>/<expert|mixed>-v0)."),
) -> None:
    """Record expert and negative episodes of ENV_ID (images, depth, state, actions, stage labels)."""
    from stagegym.data import DatasetError, collect, read_seed_ranges

    env_id = resolve_env_id(env_id)
    if format not in ("hdf5", "minari"):
        raise typer.BadParameter(f"--format must be 'hdf5' or 'minari', got {format!r}.")
    if format == "hdf5" and out is None:
        raise typer.BadParameter("give the HDF5 file to write with --out DATA.h5 (or --format minari).")
    try:
        exclude = [r for p in disjoint_from for r in read_seed_ranges(p)]
    except (FileNotFoundError, DatasetError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    try:
        stats = collect(
            env_id, episodes, negatives, out, seed=seed, width=width, height=height, camera=camera, noise=noise,
            random_share=random_share, max_steps=max_steps, overwrite=overwrite, progress=progress,
            exclude_seeds=exclude, format=format, minari_id=minari_id,
        )  # fmt: skip
    except (FileExistsError, ValueError, RuntimeError, ImportError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    kinds = ", ".join(f"{k}: {n}" for k, n in sorted(stats.kinds.items()))
    console.print(
        f"wrote {stats.episodes} episodes ({kinds}), {stats.frames} frames to {stats.path} in {stats.seconds:.1f} s "
        f"({stats.frames_per_second:.0f} frames/s)" + (f"; {stats.expert_failures} failed expert episodes skipped" if stats.expert_failures else "")
    )


@app.command("export")
def export_cmd(
    path: Path = typer.Argument(..., help="A dataset written by `stagegym demos collect` (HDF5)."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Minari datasets folder to write into (default: Minari's, $MINARI_DATASETS_PATH)."),
    minari_id: str | None = typer.Option(None, "--minari-id", help="Dataset id (default stagegym/<Task>/<expert|mixed>-v0)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a Minari dataset of that id."),
) -> None:
    """Write a demonstrations file as a Minari dataset (minari.load_dataset(ID) opens it; recover_environment() rebuilds the env)."""
    from stagegym.data import DatasetError, load
    from stagegym.data.minari_io import datasets_root, export

    try:
        ds = load(path)
        folder = export(ds, minari_id, root=out, overwrite=overwrite)
    except (FileNotFoundError, FileExistsError, DatasetError, ValueError, ImportError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    ident = folder.relative_to(datasets_root(out)).as_posix()
    console.print(f"wrote Minari dataset {ident} ({len(ds)} episodes) to {folder}; open it with minari.load_dataset({ident!r})"
                  + (f" after MINARI_DATASETS_PATH={out}" if out is not None else ""))  # fmt: skip


@app.command("info")
def info_cmd(path: str = typer.Argument(..., help="A dataset: HDF5 file, Minari dataset folder, or minari:<id>.")) -> None:
    """Print a dataset's metadata and one line per episode."""
    from stagegym.data import DatasetError, load

    try:
        ds = load(path, load_state=False)
    except (FileNotFoundError, DatasetError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    console.print(ds.summary())
    console.print(f"stages: {', '.join(f'{i}. {n}' for i, n in enumerate(ds.meta.stage_names))}; code: {ds.meta.code_version}")
    table = Table()
    for col in ("#", "kind", "seed", "steps", "success", "stage ends (frame)"):
        table.add_column(col)
    for i, ep in enumerate(ds.episodes):
        table.add_row(str(i), ep.kind, str(ep.seed), str(ep.num_steps), "yes" if ep.success else "no", " ".join(str(int(t)) for t in ep.stage_ends))
    console.print(table)


@app.command("instructions")
def instructions_cmd(
    path: Path = typer.Argument(..., help="A dataset written by `stagegym demos collect`."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for the PNGs (one row of stage-end images per set)."),
    spans: int = typer.Option(1, help="Extractions per demonstration; the extra ones with jittered time spans."),
    jitter: float = typer.Option(0.25, help="Largest shift of a jittered frame, as a fraction of its stage's length."),
    seed: int = typer.Option(0, help="Seed of the jitter."),
) -> None:
    """Extract the instruction images (the frame at each stage end) of every successful demonstration."""
    import imageio.v3 as iio
    import numpy as np

    from stagegym.data import DatasetError, instruction_images, load

    try:
        ins = instruction_images(load(path, load_state=False), spans=spans, jitter=jitter, seed=seed)
    except (FileNotFoundError, DatasetError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    out.mkdir(parents=True, exist_ok=True)
    for m in range(len(ins)):
        row = np.concatenate(list(ins.images[m]), axis=1)
        iio.imwrite(out / f"episode{ins.episode[m]:03d}_span{ins.span[m]}.png", row)
    console.print(f"wrote {len(ins)} instruction sets ({len(ins.stage_names)} stages each: {', '.join(ins.stage_names)}) to {out}")
