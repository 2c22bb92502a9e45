"""What a results-file record must hold before the bench or the report uses it.

A results file may have been merged, edited by hand or written by other code; a line that parses as
JSON but has the wrong shape (``{"status": "ok", "key": "bogus"}``, metrics as strings) used to crash
``report`` and ``bench --resume`` with a traceback. :func:`record_problem` checks a record against the
dataclasses below (with :func:`stagegym.schema.from_json`), so :func:`stagegym.bench.store.read_records`
can skip it with a warning naming the line. The schemas are *open*: fields they do not declare are
allowed (newer code may record more), but every field they declare must have its type, and a finished
run must have the metrics the tables are drawn from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from stagegym.schema import SchemaError, from_json


@dataclass
class BudgetRecord:
    SCHEMA_OPEN: ClassVar[bool] = True
    env_steps: int
    planner_iterations: int
    wall_time_s: float
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class RunRecord:
    """A run's identity (:meth:`stagegym.bench.config.RunSpec.key_dict`)."""

    SCHEMA_OPEN: ClassVar[bool] = True
    env: str
    reward: str
    agent: str
    seed: int
    budget: BudgetRecord
    episodes: int
    agent_kwargs: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    reward_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.seed < 0 or self.episodes < 1:
            raise ValueError(f"seed must be >= 0 and episodes >= 1, got {self.seed} and {self.episodes}")


def _share(x: float, what: str) -> None:
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"{what} must be a share in [0, 1], got {x}")


@dataclass
class MetricsRecord:
    """The metrics of a finished run the report reads (a run records more)."""

    SCHEMA_OPEN: ClassVar[bool] = True
    success: float
    stage_success: list[float]
    stage_mean: float
    mean_return: float | None
    eval_steps_per_s: float | None = None

    def __post_init__(self) -> None:
        _share(self.success, "success")
        _share(self.stage_mean, "stage_mean")
        if not self.stage_success:
            raise ValueError("stage_success must list one rate per stage")
        for x in self.stage_success:
            _share(x, "stage_success")


@dataclass
class TimingRecord:
    SCHEMA_OPEN: ClassVar[bool] = True
    train_s: float | None = None
    eval_s: float | None = None
    total_s: float | None = None
    started: str | None = None
    finished: str | None = None


@dataclass
class GridRecord:
    """The grid a run came from (its order orders the report's rows)."""

    SCHEMA_OPEN: ClassVar[bool] = True
    env: list[str] | None = None
    reward: list[str] | None = None
    agent: list[str] | None = None
    seeds: list[int] | None = None


@dataclass
class VersionRecord:
    SCHEMA_OPEN: ClassVar[bool] = True
    stagegym: str | None = None
    git_commit: str | None = None
    git_dirty: bool | None = None


@dataclass
class CurvePointRecord:
    SCHEMA_OPEN: ClassVar[bool] = True
    env_steps: float | None = None
    success: float | None = None
    stage_success: list[float] | None = None


@dataclass
class Record:
    """One line of a results file."""

    SCHEMA_OPEN: ClassVar[bool] = True
    key: str
    status: Literal["ok", "error"]
    run: RunRecord
    stages: list[str] | None = None
    metrics: MetricsRecord | None = None
    timing: TimingRecord | None = None
    config: GridRecord | None = None
    version: VersionRecord | None = None
    curve: list[CurvePointRecord] | None = None
    error: str | None = None

    def __post_init__(self) -> None:
        if self.status == "ok" and self.metrics is None:
            raise ValueError("a finished run ('status': 'ok') must have its metrics")
        if self.metrics is not None and self.stages is not None and len(self.stages) != len(self.metrics.stage_success):
            raise ValueError(f"{len(self.stages)} stages but {len(self.metrics.stage_success)} stage success rates")


def record_problem(rec: Any) -> str | None:
    """Why ``rec`` (a parsed JSON line) is not a usable record, or None when it is."""
    try:
        from_json(Record, rec, "record")
    except SchemaError as exc:
        return str(exc)
    return None


__all__ = ["Record", "record_problem"]
