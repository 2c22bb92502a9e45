#!/usr/bin/env python
"""Throughput of every stagegym env as a RATIO against raw MuJoCo measured in the same run.

Absolute steps/s depend on the machine; the ratios say how much the env layer (controller,
stage checks, observation building, Gymnasium wrappers) costs on top of the MuJoCo work it
cannot avoid. For each id in ``stagegym.env_ids()``:

* ``state_unwrapped`` / ``state_make``: ``env.step`` rate with random actions (seeded
  ``env.action_space``), resetting on termination/truncation, for ``env.unwrapped`` and for the
  ``gym.make`` env (TimeLimit, OrderEnforcing, PassiveEnvChecker), against raw
  ``mujoco.mj_step(model, data, nstep=frame_skip)`` calls on the same model with a fresh
  ``MjData``, replaying the exact ``ctrl`` sequence (and episode starts) the env produced, so the
  raw loop integrates the same trajectory (same contacts, same solver work). Goal: ratio >= 0.9.
* ``pixels64_make``: ``gym.make(id, obs_mode="pixels")`` (64x64 RGB) step rate against raw
  frames of the same renderer the env uses (``stagegym.sim.render.CameraRenderer(fast=True)``:
  same scene, camera and settings) on the states the env visited (restored untimed).
  Goal: ratio >= 0.8 and >= 150 env steps/s. The env step also runs the physics, so this ratio
  is below 1 by the physics' share of the step.
* ``pixels64_make_vs_default_renderer`` (information only): against a default ``mujoco.Renderer``
  with shadows and reflections off but MSAA and skybox on (what a user gets without the env's
  fast settings).
* ``pixels64_make_vs_physics+render`` (information only): against raw physics plus the env's
  render of the same steps (``1 / (1/physics + 1/render)``); its shortfall from 1 is the env's
  Python overhead in pixel mode.

How it is timed: each trajectory (``--steps`` long, ``--repeats`` times) is cut into chunks
(``--chunk`` steps, a fifth of that for pixels); every chunk is run by the env and right after
(or before: the order alternates) by its raw reference, and ``ratio`` is the median over chunks of
env rate / reference rate. Pairing neighbouring chunks cancels the bursts of other work on a
shared machine, which otherwise dominate. ``env_steps_per_s`` and ``reference_per_s`` are total
steps / total wall time. ``ratio_cpu`` uses this process's CPU time instead of wall time.
Nothing here asserts a time: ``meets_goal`` is reported, not enforced (``--check`` makes the exit
status reflect it).

Run: ``.venv/bin/python benchmarks/env_speed.py`` (about 1-2 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # ``import stagegym`` would also pick a headless backend

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import stagegym  # noqa: E402  (registers the envs)

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
STATE_GOAL = 0.9  # issue 13: the state env.step >= 0.9 of raw mj_step x frame_skip
PIXEL_GOAL = 0.8
PIXEL_MIN_RATE = 150.0
PIXEL_SIZE = 64
CSV_COLUMNS = [
    "env_id",
    "mode",
    "env_steps_per_s",
    "reference_per_s",
    "ratio",
    "goal",
    "meets_goal",
    "date",
    "mujoco_version",
    "cpu_count",
    # extra context
    "reference",
    "ratio_p25",
    "ratio_p75",
    "ratio_cpu",
    "steps",
    "repeats",
    "chunk",
    "gl_backend",
    "cpu_model",
    "python",
    "loadavg_1min",
    "stagegym_git",
]


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_describe() -> str:
    """Commit of the stagegym checkout (``-dirty`` with uncommitted changes), or '' outside git."""
    import subprocess

    root = Path(stagegym.__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def _now() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


# --------------------------------------------------------------------------- recording
@dataclass
class Trace:
    """What one env run did, so that raw MuJoCo can redo exactly the same work."""

    ctrls: np.ndarray  # (n, nu): ctrl in force during step i's physics
    starts: list[np.ndarray | None]  # physics state to restore before step i (episode start), else None
    states: np.ndarray | None = None  # (n, state size): physics state after step i (pixel mode)
    final_qpos: np.ndarray | None = None


def sample_actions(env: gym.Env, n: int, seed: int) -> list[np.ndarray]:
    space = env.action_space
    space.seed(seed)
    return [space.sample() for _ in range(n)]


def get_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    out = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, out, STATE_SPEC)
    return out


def record(env: gym.Env, actions: list[np.ndarray], seed: int, *, keep_states: bool) -> Trace:
    """Run ``env`` once (untimed; also the warm-up) and record ctrl, episode starts and states."""
    u = env.unwrapped
    model, data = u.model, u.data
    n = len(actions)
    ctrls = np.empty((n, model.nu))
    states = np.empty((n, mujoco.mj_stateSize(model, STATE_SPEC))) if keep_states else None
    starts: list[np.ndarray | None] = [None] * n
    env.reset(seed=seed)
    starts[0] = get_state(model, data)
    for i, a in enumerate(actions):
        _, _, terminated, truncated, _ = env.step(a)
        ctrls[i] = data.ctrl
        if states is not None:
            states[i] = get_state(model, data)
        if terminated or truncated:
            env.reset()
            if i + 1 < n:
                starts[i + 1] = get_state(model, data)
    return Trace(ctrls, starts, states, data.qpos.copy())


# --------------------------------------------------------------------------- the timed parts
class EnvRunner:
    """Steps the env through the recorded actions, a chunk at a time."""

    def __init__(self, env: gym.Env, actions: list[np.ndarray], seed: int) -> None:
        self.env, self.actions, self.seed = env, actions, seed

    def begin(self) -> None:
        self.env.reset(seed=self.seed)  # same seed and actions as record(): same trajectory

    def run(self, i0: int, i1: int) -> tuple[float, float]:
        step, reset = self.env.step, self.env.reset
        actions = self.actions[i0:i1]
        w0, c0 = _now()
        for a in actions:
            _, _, terminated, truncated, _ = step(a)
            if terminated or truncated:
                reset()
        w1, c1 = _now()
        return w1 - w0, c1 - c0


class RawPhysics:
    """Raw ``mj_step(nstep=frame_skip)`` on a fresh MjData, replaying the trace's ctrl sequence."""

    def __init__(self, model: mujoco.MjModel, trace: Trace, frame_skip: int) -> None:
        self.model, self.trace, self.frame_skip = model, trace, frame_skip
        self.data = mujoco.MjData(model)

    def begin(self) -> None:
        pass  # step 0 always restores the first episode's start state

    def run(self, i0: int, i1: int) -> tuple[float, float]:
        model, data, nstep = self.model, self.data, self.frame_skip
        mj_step, set_state, spec = mujoco.mj_step, mujoco.mj_setState, STATE_SPEC
        ctrl, ctrls, starts = data.ctrl, self.trace.ctrls, self.trace.starts
        w0, c0 = _now()
        for i in range(i0, i1):
            s0 = starts[i]
            if s0 is not None:
                set_state(model, data, s0, spec)
            ctrl[:] = ctrls[i]
            mj_step(model, data, nstep=nstep)
        w1, c1 = _now()
        return w1 - w0, c1 - c0

    def replay_error(self) -> float:
        """After a full pass: how far the raw replay ended from the env (0 when the work matched)."""
        return float(np.max(np.abs(self.data.qpos - self.trace.final_qpos)))


@dataclass(frozen=True)
class RenderSettings:
    """What a renderer draws: scene flags (mjtRndFlag) and multisampling (MSAA) samples."""

    flags: tuple[int, ...]
    samples: int

    def describe(self) -> str:
        off = [f.name[len("mjRND_"):].lower() for f in _RND_FLAGS if not self.flags[int(f)] and f.name in _DEFAULT_ON]
        return f"{'no ' + '/'.join(off) if off else 'all effects'}, MSAA {self.samples}"


_RND_FLAGS = [f for f in mujoco.mjtRndFlag.__members__.values() if f.name != "mjNRNDFLAG"]
_DEFAULT_ON = ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_HAZE")


def plain_settings(model: mujoco.MjModel) -> RenderSettings:
    """The reference of the goal: a default mujoco.Renderer with shadows and reflections off."""
    flags = list(mujoco.MjvScene(model, maxgeom=1).flags)
    flags[int(mujoco.mjtRndFlag.mjRND_SHADOW)] = 0
    flags[int(mujoco.mjtRndFlag.mjRND_REFLECTION)] = 0
    return RenderSettings(tuple(int(f) for f in flags), int(model.vis.quality.offsamples))


class RawRenderer:
    """A plain mujoco.Renderer on the env's model and camera, with the given settings."""

    def __init__(self, model: mujoco.MjModel, trace: Trace, camera: str, width: int, height: int, settings: RenderSettings) -> None:
        self.model, self.trace, self.camera = model, trace, camera
        self.data = mujoco.MjData(model)
        quality = model.vis.quality
        samples, quality.offsamples = quality.offsamples, settings.samples  # read when the context is made
        try:
            self.renderer = mujoco.Renderer(model, height=height, width=width)
        finally:
            quality.offsamples = samples
        self.renderer.scene.flags[:] = settings.flags

    def begin(self) -> None:
        pass

    def run(self, i0: int, i1: int) -> tuple[float, float]:
        """update_scene + render of the states after steps i0..i1 (restoring a state is not timed)."""
        model, data, r, cam = self.model, self.data, self.renderer, self.camera
        perf, cpu = time.perf_counter, time.process_time
        wall_s = cpu_s = 0.0
        for s in self.trace.states[i0:i1]:
            mujoco.mj_setState(model, data, s, STATE_SPEC)
            mujoco.mj_forward(model, data)
            w0, c0 = perf(), cpu()
            r.update_scene(data, camera=cam)
            r.render()
            wall_s += perf() - w0
            cpu_s += cpu() - c0
        return wall_s, cpu_s

    def close(self) -> None:
        self.renderer.close()


class SameRenderer(RawRenderer):
    """The env's own observation renderer class and settings (``CameraRenderer(fast=True)``) on a
    separate MjData: the same scene drawn the same way, without the env around it."""

    def __init__(self, model: mujoco.MjModel, trace: Trace, camera: str, width: int, height: int) -> None:
        from stagegym.sim.render import CameraRenderer

        self.model, self.trace, self.camera = model, trace, camera
        self.data = mujoco.MjData(model)
        self._cam = CameraRenderer(model, camera, width, height, fast=True)
        self.renderer = self._cam._ensure()

    def close(self) -> None:
        self._cam.close()


@dataclass
class Timing:
    """Per-chunk times (seconds) of the env and of each reference, chunks paired by index."""

    steps: list[int] = field(default_factory=list)
    env: list[tuple[float, float]] = field(default_factory=list)
    refs: dict[str, list[tuple[float, float]]] = field(default_factory=dict)


def interleaved(env: EnvRunner, refs: dict[str, RawPhysics | RawRenderer], n: int, chunk: int, repeats: int) -> Timing:
    """Run env and references chunk by chunk, alternating who goes first, ``repeats`` times."""
    timing = Timing(refs={name: [] for name in refs})
    k = 0
    for _ in range(repeats):
        env.begin()
        for ref in refs.values():
            ref.begin()
        for i0 in range(0, n, chunk):
            i1 = min(i0 + chunk, n)
            if k % 2 == 0:
                timing.env.append(env.run(i0, i1))
                for name, ref in refs.items():
                    timing.refs[name].append(ref.run(i0, i1))
            else:
                for name, ref in refs.items():
                    timing.refs[name].append(ref.run(i0, i1))
                timing.env.append(env.run(i0, i1))
            timing.steps.append(i1 - i0)
            k += 1
    return timing


# --------------------------------------------------------------------------- results
@dataclass
class Result:
    env_id: str
    mode: str
    steps: list[int]  # per chunk
    env_t: list[tuple[float, float]]  # (wall, cpu) seconds per chunk
    ref_t: list[tuple[float, float]]
    reference: str
    goal: str
    meets: bool | None
    total_steps: int
    repeats: int
    chunk: int

    def _ratios(self, clock: int) -> list[float]:
        # env rate / ref rate over the same steps = ref time / env time
        return [r[clock] / e[clock] for e, r in zip(self.env_t, self.ref_t) if e[clock] > 0 and r[clock] > 0]

    @property
    def ratios(self) -> list[float]:
        return self._ratios(0)

    @property
    def ratio(self) -> float:
        return statistics.median(self.ratios)

    @property
    def ratio_cpu(self) -> float:
        return statistics.median(self._ratios(1))

    def ratio_quantile(self, q: float) -> float:
        return float(np.quantile(self.ratios, q))

    @property
    def env_rate(self) -> float:
        return sum(self.steps) / sum(t[0] for t in self.env_t)

    @property
    def ref_rate(self) -> float:
        return sum(self.steps) / sum(t[0] for t in self.ref_t)


def state_results(env_id: str, steps: int, repeats: int, chunk: int, seed: int) -> list[Result]:
    made = gym.make(env_id)
    bare = made.unwrapped
    model, frame_skip = bare.model, int(bare.frame_skip)
    actions = sample_actions(made, steps, seed)
    out = []
    for mode, env in (("state_unwrapped", bare), ("state_make", made)):
        trace = record(env, actions, seed, keep_states=False)  # gym.make's TimeLimit resets differ
        raw = RawPhysics(model, trace, frame_skip)
        raw.run(0, steps)  # warm-up, and check that the replay does the env's work
        err = raw.replay_error()
        if err > 1e-6:
            print(f"  note: {mode}: raw replay ends {err:.2g} away from the env's final qpos (trajectories diverged)")
        timing = interleaved(EnvRunner(env, actions, seed), {"physics": raw}, steps, chunk, repeats)
        res = Result(
            env_id, mode, timing.steps, timing.env, timing.refs["physics"], f"mj_step(nstep={frame_skip})",
            f">={STATE_GOAL}", None, steps, repeats, chunk,
        )
        res.meets = res.ratio >= STATE_GOAL
        out.append(res)
    made.close()
    return out


def pixel_results(env_id: str, steps: int, repeats: int, chunk: int, seed: int) -> list[Result]:
    env = gym.make(env_id, obs_mode="pixels", width=PIXEL_SIZE, height=PIXEL_SIZE)
    u = env.unwrapped
    model, frame_skip = u.model, int(u.frame_skip)
    actions = sample_actions(env, steps, seed)
    trace = record(env, actions, seed, keep_states=True)  # also creates the env's GL context
    obs = env.reset(seed=seed)[0]
    if getattr(obs, "shape", None) != (PIXEL_SIZE, PIXEL_SIZE, 3):
        raise RuntimeError(f"{env_id}: pixel obs has shape {getattr(obs, 'shape', type(obs))}, expected 64x64x3")
    plain = plain_settings(model)
    refs: dict[str, RawPhysics | RawRenderer] = {
        "same": SameRenderer(model, trace, u.camera, PIXEL_SIZE, PIXEL_SIZE),
        "plain": RawRenderer(model, trace, u.camera, PIXEL_SIZE, PIXEL_SIZE, plain),
        "physics": RawPhysics(model, trace, frame_skip),
    }
    for ref in refs.values():
        ref.run(0, steps)  # warm-up (shader JIT on llvmpipe)
    timing = interleaved(EnvRunner(env, actions, seed), refs, steps, chunk, repeats)
    for ref in refs.values():
        if isinstance(ref, RawRenderer):
            ref.close()
    env.close()

    size = f"{PIXEL_SIZE}x{PIXEL_SIZE}"
    main = Result(
        env_id, f"pixels{PIXEL_SIZE}_make", timing.steps, timing.env, timing.refs["same"],
        f"the env's renderer alone, {size} (CameraRenderer fast: no shadow/reflection/skybox/MSAA)",
        f">={PIXEL_GOAL} and >={PIXEL_MIN_RATE:g}/s", None, steps, repeats, chunk,
    )
    main.meets = main.ratio >= PIXEL_GOAL and main.env_rate >= PIXEL_MIN_RATE
    out = [main]
    out.append(Result(
        env_id, f"pixels{PIXEL_SIZE}_make_vs_default_renderer", timing.steps, timing.env, timing.refs["plain"],
        f"default mujoco.Renderer {size} ({plain.describe()})", "", None, steps, repeats, chunk,
    ))
    both = [(r[0] + p[0], r[1] + p[1]) for r, p in zip(timing.refs["same"], timing.refs["physics"])]
    out.append(Result(
        env_id, f"pixels{PIXEL_SIZE}_make_vs_physics+render", timing.steps, timing.env, both,
        f"mj_step(nstep={frame_skip}) + the env's render", "", None, steps, repeats, chunk,
    ))
    return out


def csv_row(res: Result, meta: dict[str, str | int]) -> dict[str, str]:
    return {
        "env_id": res.env_id,
        "mode": res.mode,
        "env_steps_per_s": f"{res.env_rate:.1f}",
        "reference_per_s": f"{res.ref_rate:.1f}",
        "ratio": f"{res.ratio:.3f}",
        "goal": res.goal,
        "meets_goal": "" if res.meets is None else str(res.meets),
        "reference": res.reference,
        "ratio_p25": f"{res.ratio_quantile(0.25):.3f}",
        "ratio_p75": f"{res.ratio_quantile(0.75):.3f}",
        "ratio_cpu": f"{res.ratio_cpu:.3f}",
        "steps": str(res.total_steps),
        "repeats": str(res.repeats),
        "chunk": str(res.chunk),
        **{k: str(v) for k, v in meta.items()},
    }


def write_csv(path: Path, rows: list[dict[str, str]], append: bool) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not (append and path.exists() and path.stat().st_size > 0)
    if not new:  # appending needs the same header; start over if it changed
        with path.open(newline="") as f:
            header = next(csv.reader(f), [])
        if header != CSV_COLUMNS:
            print(f"{path}: header differs from this script's columns; overwriting.")
            new = True
    with path.open("w" if new else "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        if new:
            writer.writeheader()
        writer.writerows(rows)


def print_table(results: list[Result], meta: dict[str, str | int]) -> None:
    title = (
        f"stagegym env speed: mujoco {meta['mujoco_version']}, {meta['cpu_count']} CPUs "
        f"({meta['cpu_model']}), MUJOCO_GL={meta['gl_backend']}, load {meta['loadavg_1min']}"
    )
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # pragma: no cover - rich is a stagegym dependency
        print(title)
        for r in results:
            print(f"{r.env_id:26} {r.mode:36} {r.env_rate:9.1f} {r.ref_rate:9.1f} {r.ratio:6.3f} {r.goal} {r.meets}")
        return
    table = Table(title=title)
    for col, kw in (
        ("env_id", {}),
        ("mode", {}),
        ("env steps/s", {"justify": "right"}),
        ("reference/s", {"justify": "right"}),
        ("reference", {}),
        ("ratio [p25-p75]", {"justify": "right"}),
        ("CPU-time ratio", {"justify": "right"}),
        ("goal", {}),
        ("meets", {}),
    ):
        table.add_column(col, **kw)
    for r in results:
        meets = "-" if r.meets is None else ("[green]yes[/]" if r.meets else "[red]no[/]")
        table.add_row(
            r.env_id,
            r.mode,
            f"{r.env_rate:.0f}",
            f"{r.ref_rate:.0f}",
            r.reference,
            f"{r.ratio:.3f} [{r.ratio_quantile(0.25):.2f}-{r.ratio_quantile(0.75):.2f}]",
            f"{r.ratio_cpu:.3f}",
            r.goal or "(info)",
            meets,
        )
    console = Console() if sys.stdout.isatty() else Console(width=200)
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=500, help="env steps per state-obs trajectory (default 500)")
    parser.add_argument("--pixel-steps", type=int, default=None, help="env steps per pixel trajectory (default steps/4, at least 50)")
    parser.add_argument("--repeats", type=int, default=5, help="passes over each trajectory (default 5)")
    parser.add_argument("--chunk", type=int, default=50, help="steps per paired env/reference chunk in state mode; pixels use a fifth (default 50)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env", action="append", dest="env_ids", metavar="ID", help="only this env id (repeatable); default: all of stagegym.env_ids()")
    parser.add_argument("--modes", default="state,pixels", help="comma list of state,pixels (default both)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "env_speed.csv", help="CSV file (default benchmarks/env_speed.csv)")
    parser.add_argument("--overwrite", action="store_true", help="replace the CSV instead of appending this run's rows")
    parser.add_argument("--check", action="store_true", help="exit with status 1 when a goal is not met")
    args = parser.parse_args(argv)

    env_ids = args.env_ids or stagegym.env_ids()
    unknown = sorted(set(env_ids) - set(stagegym.env_ids()))
    if unknown:
        parser.error(f"unknown env ids {unknown}; registered: {stagegym.env_ids()}")
    modes = {m.strip() for m in args.modes.split(",") if m.strip()}
    if not modes or not modes <= {"state", "pixels"}:
        parser.error(f"--modes takes state and/or pixels, got {args.modes!r}")
    if args.steps < 10 or args.repeats < 1 or args.chunk < 5:
        parser.error("--steps must be >= 10, --repeats >= 1 and --chunk >= 5")
    pixel_steps = args.pixel_steps or max(50, args.steps // 4)
    pixel_chunk = max(1, args.chunk // 5)

    meta: dict[str, str | int] = {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "mujoco_version": mujoco.__version__,
        "cpu_count": cpu_count(),
        "gl_backend": os.environ.get("MUJOCO_GL", ""),
        "cpu_model": cpu_model(),
        "python": platform.python_version(),
        "loadavg_1min": f"{os.getloadavg()[0]:.2f}",  # other work on the machine makes timings noisy
        "stagegym_git": git_describe(),
    }
    results: list[Result] = []
    t_start = time.perf_counter()
    for env_id in env_ids:
        if "state" in modes:
            print(f"{env_id}: state obs, {args.repeats} x {args.steps} steps ...", flush=True)
            results += state_results(env_id, args.steps, args.repeats, args.chunk, args.seed)
        if "pixels" in modes:
            print(f"{env_id}: pixels {PIXEL_SIZE}x{PIXEL_SIZE}, {args.repeats} x {pixel_steps} steps ...", flush=True)
            results += pixel_results(env_id, pixel_steps, args.repeats, pixel_chunk, args.seed)
    print(f"done in {time.perf_counter() - t_start:.0f} s")
    load = os.getloadavg()[0]
    if load > meta["cpu_count"] - 0.5:
        print(f"note: load average {load:.2f} on {meta['cpu_count']} CPUs at the end of the run; other work inflates the spread")

    print_table(results, meta)
    write_csv(args.out, [csv_row(r, meta) for r in results], append=not args.overwrite)
    print(f"wrote {args.out}")
    if args.check and any(r.meets is False for r in results):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
