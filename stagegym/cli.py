"""The ``stagegym`` command line: list environments, play episodes and record videos."""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import typer
from rich.console import Console
from rich.table import Table

import stagegym
from stagegym.bench_cli import app as bench_app
from stagegym.data_cli import app as demos_app
from stagegym.rewards_cli import app as rewards_app

app = typer.Typer(add_completion=False, no_args_is_help=True, help="stagegym: multi-stage robot tasks with ground-truth stage progress.")
app.add_typer(bench_app)  # `stagegym bench` and `stagegym report`
app.add_typer(demos_app, name="demos")
app.add_typer(rewards_app, name="rewards")
console = Console()


def _check_env_id(env_id: str) -> str:
    try:
        return stagegym.resolve_env_id(env_id)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


@app.command()
def envs() -> None:
    """List the registered environments with their stages and spaces."""
    table = Table(title="stagegym environments")
    table.add_column("id", no_wrap=True)  # ids are copied from here: never broken across lines
    for col in ("robot", "stages", "obs (state)", "action"):
        table.add_column(col)
    for env_id in stagegym.env_ids():
        env = gym.make(env_id)
        task = env.unwrapped.task
        stages = "\n".join(f"{i}. {s.name}" for i, s in enumerate(task.stages))
        table.add_row(env_id, task.robot, stages, str(env.observation_space.shape), str(env.action_space.shape))
        env.close()
    console.print(table)


@app.command()
def play(
    env_id: str = typer.Argument(..., help="Env id, e.g. stagegym/Tetris-v0 (or just Tetris)."),
    expert: bool = typer.Option(False, "--expert", help="Drive the env with its scripted expert (default: random actions)."),
    mistake: str | None = typer.Option(None, help="Expert mistake mode (see the task's Expert class)."),
    noise: float = typer.Option(0.0, help="Std of Gaussian noise added to expert actions."),
    seed: int = typer.Option(0, min=0, help="Episode seed (a non-negative integer)."),
    video: Path | None = typer.Option(None, help="Write an MP4 of the presentation camera here."),
    size: int = typer.Option(256, help="Video frame size (pixels, square)."),
    season: str | None = typer.Option(None, help="Season of the wheel-loader site: summer, autumn or winter (PileLoading)."),
    cloth: str | None = typer.Option(None, help="Cloths of Cloth Fold: trained, untrained, all, or a type A-F (ClothFold)."),
) -> None:
    """Run one episode, print stage events as they happen, optionally record a video."""
    env_id = _check_env_id(env_id)
    if mistake is not None and not expert:
        raise typer.BadParameter("--mistake needs --expert.")
    extra = {k: v for k, v in (("season", season), ("cloth", cloth)) if v is not None}
    try:
        env = gym.make(env_id, render_mode="rgb_array" if video else None, render_width=size, render_height=size, **extra)
    except (TypeError, ValueError) as exc:  # a season for an env without seasons, or an unknown season
        raise typer.BadParameter(f"--{next(iter(extra))}: {exc}" if extra else str(exc)) from None
    obs, info = env.reset(seed=seed)
    task = env.unwrapped.task
    try:
        policy = env.unwrapped.expert(noise=noise, mistake=mistake) if expert else None
    except ValueError as exc:  # an unknown mistake mode or a bad noise: the message lists the choices
        env.close()
        raise typer.BadParameter(str(exc)) from None
    env.action_space.seed(seed)
    frames = [env.render()] if video else []
    console.print(f"[bold]{env_id}[/] seed={seed} driver={'expert' if expert else 'random'}"
                  + (f" mistake={mistake}" if mistake else ""))
    ret, steps, t0 = 0.0, 0, time.perf_counter()
    while True:
        action = policy.act(obs) if policy else env.action_space.sample()
        obs, reward, terminated, truncated, info = env.step(action)
        ret += float(reward)
        steps += 1
        if video:
            frames.append(env.render())
        if info["stage_completed"] >= 0:
            k = info["stage_completed"]
            console.print(f"  step {steps:4d}  stage {k} [green]{task.stages[k].name}[/] done")
        if terminated or truncated:
            break
    dt = time.perf_counter() - t0
    status = "[green]success[/]" if info["is_success"] else f"[red]stopped at stage {info['stage']} ({task.stages[info['stage']].name})[/]"
    if info.get("sim_unstable"):
        status += " [red](physics diverged)[/]"
    console.print(f"{status}: {info['stage']}/{task.num_stages} stages, return {ret:.3f}, {steps} steps, {steps / dt:.0f} steps/s")
    if video:
        import imageio.v2 as imageio

        video.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimwrite(video, np.stack(frames), fps=env.metadata["render_fps"], macro_block_size=1)
        console.print(f"video: {video} ({len(frames)} frames)")
    env.close()


@app.command()
def teleop(
    env_id: str = typer.Argument("stagegym/ClothFold-v0", help="A task with teleoperation levels (ClothFold)."),
    out: Path = typer.Option(..., help="The demonstrations file to write (HDF5, the `demos collect` format)."),
    episodes: int = typer.Option(1, min=1, help="Demonstrations to record."),
    seed: int = typer.Option(0, min=0, help="Seed of the first episode (one more per episode)."),
    scripted: bool = typer.Option(False, "--scripted", help="The scripted operator plays the three levels (no display needed)."),
    cloth: str = typer.Option("trained", help="Cloths: trained, untrained, all, or a type A-F."),
    width: int = typer.Option(64, help="Head-camera image width in the demonstrations."),
    height: int = typer.Option(64, help="Head-camera image height."),
    overwrite: bool = typer.Option(False, help="Replace --out if it exists."),
) -> None:
    """Record demonstrations by teleoperation at the three command levels (automatic grasp, manual hand, END).

    A person drives the robot in a window (pygame; keys shown in its title); --scripted records the scripted
    operator instead. Episodes hold the head camera's images, the 14 motor signals in the state, the actions
    and each action's command level (infos/command).
    """
    from stagegym.data.collect import collect
    from stagegym.envs.nextage.teleop import HELP, Aborted, KeyboardOperator

    env_id = _check_env_id(env_id)
    operators: list[KeyboardOperator] = []

    def person(env):
        operators.append(KeyboardOperator(env))
        return operators[-1]

    if not scripted:
        console.print(HELP)
    try:
        stats = collect(env_id, episodes, 0, out, seed=seed, width=width, height=height, noise=0.0, successful_only=False,
                        env_kwargs={"cloth": cloth}, overwrite=overwrite, driver=None if scripted else person)  # fmt: skip
    except (RuntimeError, ValueError, FileExistsError) as exc:
        raise typer.BadParameter(str(exc)) from None
    except Aborted:
        console.print(f"stopped; the episodes finished before it are in {out}")
        return
    finally:
        for op in operators:
            op.close()
    console.print(f"{stats.episodes} demonstrations in {stats.path} ({stats.frames} frames)")


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
