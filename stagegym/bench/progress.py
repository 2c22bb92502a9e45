"""The bench's live view: a rich progress bar (runs done/total, what is running, elapsed, ETA) and one
line per finished run, so a long grid shows its numbers as they come rather than only at the end."""

from __future__ import annotations

import time
from typing import Any

from stagegym.bench.config import RunSpec


class BenchProgress:
    """Context manager around ``rich.progress.Progress``; with ``enabled=False`` it prints nothing
    (``--quiet``) but still counts, so callers need no second code path."""

    def __init__(self, console: Any, total: int, done: int, *, enabled: bool) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.console, self.total, self.done0, self.enabled = console, total, done, enabled
        self.t0 = time.perf_counter()
        self.new = 0
        self.progress = Progress(
            SpinnerColumn(),
            TextColumn("[bold]bench[/]"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"),
            TextColumn("{task.description}"),
            console=console,
            disable=not enabled,
        )
        self.task = self.progress.add_task("", total=total, completed=done, eta="?")

    def __enter__(self) -> BenchProgress:
        if self.done0:
            self.console.print(f"{self.done0}/{self.total} runs already recorded, skipped (resume).")
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def running(self, specs: list[RunSpec]) -> None:
        self.progress.update(self.task, description="running: " + ", ".join(s.label() for s in specs) if specs else "")

    def in_flight(self, n: int) -> None:
        self.progress.update(self.task, description=f"{n} runs queued/running on Ray")

    def finished(self, spec: RunSpec, rec: dict[str, Any]) -> None:
        self.new += 1
        elapsed = time.perf_counter() - self.t0
        remaining = self.total - self.done0 - self.new
        eta = elapsed / self.new * remaining
        self.progress.update(self.task, advance=1, eta=fmt_seconds(eta) if remaining else "0s")
        secs = rec.get("timing", {}).get("total_s", 0.0)
        if rec.get("status") == "ok" and self.enabled:
            m = rec["metrics"]
            stages = "/".join(f"{100 * x:.0f}" for x in m["stage_success"])
            self.console.print(
                f"[green]done[/] {spec.label()}: success {100 * m['success']:.0f}% (stages {stages}%), "
                f"return {m['mean_return']:.3f}, {secs:.1f}s"
            )
        elif self.enabled:
            self.console.print(f"[red]failed[/] {spec.label()}: {rec.get('error')}")


def fmt_seconds(s: float) -> str:
    """``75.2`` -> ``"1m15s"``; under a minute, ``"42s"``."""
    s = int(round(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


__all__ = ["BenchProgress", "fmt_seconds"]
