"""Task descriptions: the ordered stages of a task and the limits every env of it shares."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Stage:
    """One stage of a multi-stage task.

    ``name`` is a short identifier (used in tables and CLI output), ``description`` says in words
    what the physical success predicate checks, so a reader of a results table knows what
    "stage 2 done" meant.
    """

    name: str
    description: str


@dataclass(frozen=True)
class TaskSpec:
    """Static facts about a task: its stages in order and how episodes are bounded.

    Attributes:
        name: Task name as in the env id (``stagegym/<name>-v0``).
        robot: Robot family, e.g. ``"abb_yumi"``.
        stages: The stages, in the order they must be completed.
        max_episode_steps: Time limit applied by ``gym.make``.
        control_hz: Control frequency (env steps per simulated second).
        cameras: Named cameras available for observations; the first is the default.
        presentation_camera: Camera used by ``render()``.
    """

    name: str
    robot: str
    stages: tuple[Stage, ...]
    max_episode_steps: int
    control_hz: float
    cameras: tuple[str, ...]
    presentation_camera: str
    paper: str = field(default="")

    def __post_init__(self) -> None:
        if not self.stages:
            raise ValueError(f"task {self.name!r} has no stages")
        names = [s.name for s in self.stages]
        if len(set(names)) != len(names):
            raise ValueError(f"task {self.name!r} has duplicate stage names: {names}")

    @property
    def num_stages(self) -> int:
        return len(self.stages)

    @property
    def stage_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)

    @property
    def env_id(self) -> str:
        return f"stagegym/{self.name}-v0"
