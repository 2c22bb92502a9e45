"""``stagegym bench`` and ``stagegym report``: a typer sub-app (merged into the main CLI with
``app.add_typer(bench_app)``; runnable alone as ``python -m stagegym.bench_cli``).

The ``bench`` flags are generated from :class:`stagegym.bench.config.BenchConfig`, so every field
is a flag and a TOML key with the same name and help; precedence is defaults < ``--config`` file <
flags. ``stagegym bench`` with no arguments runs the quick grid into ``runs/quick/``.
"""

from __future__ import annotations

import dataclasses
import inspect
import time
import typing
from pathlib import Path
from typing import Any, List, Optional

import typer
from rich.console import Console
from rich.table import Table

from stagegym.bench.config import BenchConfig, load_toml, make_config

app = typer.Typer(add_completion=False, help="Benchmark grids (bench) and their reports (report).")
console = Console()


def _flag_type(hint: Any) -> Any:
    """The typer type of a config field (lists as repeatable options, seeds as strings for ranges)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (list, List):
        return List[str]  # seeds too: "0-4" and "0,1" are parsed by make_config
    if args and typing.get_origin(hint) is not list:  # X | None
        return _flag_type(args[0])
    return hint


def _config_parameters() -> list[inspect.Parameter]:
    hints = typing.get_type_hints(BenchConfig)
    params = []
    for f in dataclasses.fields(BenchConfig):
        if not f.metadata.get("cli", True):
            continue
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        help_text = f"{f.metadata.get('help', '')} (default: {default})"
        typ = _flag_type(hints[f.name])
        decl = f"{flag}/--no-{flag[2:]}" if typ is bool else flag
        params.append(
            inspect.Parameter(
                f.name,
                inspect.Parameter.KEYWORD_ONLY,
                default=typer.Option(None, decl, help=help_text, show_default=False),
                annotation=Optional[typ],
            )
        )
    return params


def _extra_parameters() -> list[inspect.Parameter]:
    def opt(name: str, typ: Any, *decls: str, help: str) -> inspect.Parameter:
        default = typer.Option(False if typ is bool else None, *decls, help=help)
        return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=typ if typ is bool else Optional[typ])

    return [
        opt("config", Path, "--config", help="TOML grid file (keys = the flags' names with '_'); flags override it."),
        opt("list_agents", bool, "--list-agents", help="List the registered agents and whether they import, then exit."),
        opt("print_config", bool, "--print-config", help="Print the effective config as TOML, then exit."),
        opt("dry_run", bool, "--dry-run", help="Show the planned runs (and those already recorded), then exit."),
        opt("quiet", bool, "--quiet", help="No live progress or per-run lines."),
        opt(
            "allow_import",
            bool,
            "--allow-import",
            help="Let the grid name agents as 'module:Class', which imports and runs that code (a grid file is code then).",
        ),
    ]


def _fail(msg: str, code: int = 2) -> typer.Exit:
    from rich.markup import escape

    console.print(f"[red]error:[/] {escape(msg)}", highlight=False)  # messages quote lists: '[...]' is not markup
    return typer.Exit(code)


def bench(**kwargs: Any) -> None:
    """Run a benchmark grid (env x reward x agent x seed), append one JSON record per finished run,
    then write the report and print the main table. No arguments: the quick grid into runs/quick/."""
    from stagegym.plugins import PluginError

    config_path = kwargs.pop("config")
    list_agents, print_config = kwargs.pop("list_agents"), kwargs.pop("print_config")
    dry_run, quiet, allow_import = kwargs.pop("dry_run"), kwargs.pop("quiet"), kwargs.pop("allow_import")
    if list_agents:
        _print_agents()
        return
    try:
        cfg = make_config(load_toml(config_path) if config_path else None, **kwargs)
    except (ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    if print_config:
        console.print(config_toml(cfg), markup=False, highlight=False)
        return

    from stagegym.bench.run import plan_bench, run_bench
    from stagegym.bench.store import BenchBusyError, ResultsWriteError

    t0 = time.perf_counter()
    try:
        plan = plan_bench(cfg, allow_import=allow_import)
    except (ValueError, FileExistsError, FileNotFoundError, PluginError) as exc:
        raise _fail(str(exc)) from None
    cfg = plan.config
    for name, why in plan.skipped_agents.items():
        console.print(f"[yellow]note:[/] skipping agent {name!r}: {why}")
    agents = sorted({s.agent for s in plan.runs}, key=[s.agent for s in plan.runs].index)
    console.print(
        f"[bold]{cfg.name}[/]: {len(cfg.env)} env x {len(cfg.reward)} reward x {len(agents)} agent x {len(cfg.seeds)} seed "
        f"= {len(plan.runs)} runs ({len(plan.todo)} to do), backend {cfg.backend}"
        + (f" x{cfg.workers}" if cfg.backend == "local" else "")
        + f", results -> {cfg.out_path}"
    )
    from stagegym.bench.learned import needs_preparing, prepare, quality_rows, write_quality

    pairs = needs_preparing(cfg)
    if dry_run:
        for env, reward in pairs:
            console.print(f"  prepare  {reward} on {env}: demos, fit and held-out quality (cached in {cfg.cache_dir})")
        todo = {s.key for s in plan.todo}
        for s in plan.runs:
            console.print(f"  {'todo' if s.key in todo else 'done'}  {s.label()}  budget={s.budget} episodes={s.episodes}")
        return
    if pairs:
        console.print(f"learned rewards: {len(pairs)} to fit and judge on held-out seeds (cached in {cfg.cache_dir})")
        try:
            prepared = prepare(cfg, cache=Path(cfg.cache_dir), demos=cfg.demos, negatives=max(cfg.demos // 2, 1), heldout_demos=cfg.heldout,
                               heldout_negatives=cfg.heldout, log=console.print)  # fmt: skip
            plan = plan_bench(cfg, allow_import=allow_import, models={k: v.model_path for k, v in prepared.items()})
        except (ValueError, RuntimeError) as exc:
            raise _fail(str(exc)) from None
        write_quality(prepared, cfg.report_path / "reward_quality.json")
        _print_rows("Learned rewards on held-out seeds", *quality_rows(prepared))
    try:
        result = run_bench(cfg, plan=plan, console=console, show_progress=not quiet)
    except BenchBusyError as exc:
        raise _fail(str(exc), 1) from None
    except ResultsWriteError as exc:
        raise _fail(str(exc), 1) from None
    if result.moved_to:
        console.print(f"moved the old results to {result.moved_to}")
    console.print(f"{len(result.new_records)} runs in {result.seconds:.1f}s ({len(result.failed)} failed); results: {result.out}")
    if cfg.report and result.out.exists():
        from stagegym.bench.report import NoRecordsError, write_report

        try:
            rep = write_report(result.out, cfg.report_path, reps=cfg.bootstrap_reps)
        except (NoRecordsError, ValueError) as exc:
            console.print(f"[yellow]no report:[/] {exc}")
        else:
            _print_table(rep)
            console.print(f"report: {rep.markdown} (+ {', '.join(p.name for p in rep.images)})")
    console.print(f"total {time.perf_counter() - t0:.1f}s")
    if result.failed:
        console.print(f"[red]{len(result.failed)} runs failed[/] (errors in the report); the same command retries them.")
        raise typer.Exit(1)
    if result.interrupted:
        raise typer.Exit(130)


bench.__signature__ = inspect.Signature(_extra_parameters() + _config_parameters())  # type: ignore[attr-defined]
bench.__annotations__ = {p.name: p.annotation for p in bench.__signature__.parameters.values()}  # type: ignore[attr-defined]
app.command("bench")(bench)


@app.command("report")
def report(
    results: Path = typer.Argument(..., help="Results JSONL written by `stagegym bench`."),
    out: Optional[Path] = typer.Option(None, "--out", help="Report folder (default: the results file's folder)."),
    reps: int = typer.Option(2000, help="Bootstrap resamples for the confidence intervals."),
    seed: int = typer.Option(0, help="Seed of the bootstrap."),
) -> None:
    """Write markdown tables (BODA Table I layout, IQM aggregates, every run) and PNG plots for a results file."""
    from stagegym.bench.report import NoRecordsError, write_report

    try:
        rep = write_report(results, out, reps=reps, seed=seed)
    except NoRecordsError as exc:
        raise _fail(str(exc), 1) from None
    except (FileNotFoundError, ValueError) as exc:
        raise _fail(str(exc)) from None
    _print_table(rep)
    console.print(f"report: {rep.markdown} (+ {', '.join(p.name for p in rep.images) or 'no plots: no finished runs'})")


# ---------------------------------------------------------------------- helpers
def _print_rows(title: str, header: list[str], rows: list[list[str]]) -> None:
    table = Table(title=title)
    for col in header:
        table.add_column(col)
    for row in rows:
        table.add_row(*row)
    console.print(table)


def _print_table(rep: Any) -> None:
    if getattr(rep, "quality_rows", None):
        _print_rows("Learned rewards on held-out seeds", rep.quality_header, rep.quality_rows)
    table = Table(title=f"Performance and comparison ({rep.n_ok} runs" + (f", {rep.n_failed} failed" if rep.n_failed else "") + ")")
    for col in rep.header:
        table.add_column(col, justify="right" if col.startswith("St.") or col == "S. R." else "left")
    for row in rep.rows:
        table.add_row(*row)
    console.print(table)


def _print_agents() -> None:
    """The ``stagegym.agents`` entry points with each class's cost and doc, and why one does not import."""
    from stagegym.bench.agents import list_agents

    table = Table(title="agents (stagegym bench --agent NAME, or --agent package.module:Class)")
    for col in ("name", "target", "cost", "imports", "what"):
        table.add_column(col)
    for row in list_agents():
        imports = "[green]yes[/]" if row.imports else "[red]no[/]"
        table.add_row(row.name, row.target, "" if row.cost is None else str(row.cost), imports, row.doc or row.error)
    console.print(table)


def config_toml(cfg: BenchConfig) -> str:
    """The config as TOML (what ``--config`` reads back); None fields are left out (TOML has no null)."""
    data = {k: v for k, v in cfg.to_dict().items() if v is not None}
    try:
        import tomli_w
    except ImportError:
        raise _fail("--print-config needs tomli-w: pip install tomli-w") from None
    return tomli_w.dumps(data)


if __name__ == "__main__":  # pragma: no cover
    app()
