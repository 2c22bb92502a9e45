#!/usr/bin/env python
"""Throughput of every stagegym env as a RATIO against raw MuJoCo measured in the same run.

Absolute steps/s depend on the machine; the ratios say how much the env layer (controller,
stage checks, observation building, Gymnasium wrappers) costs on top of the MuJoCo work it
cannot avoid. For each id in ``stagegym.env_ids()``:

* ``state_unwrapped`` / ``state_make``: ``env.step`` per second with random actions (seeded
  ``env.action_space``), resetting on termination/truncation, for ``env.unwrapped`` and for the
  ``gym.make`` env (TimeLimit, OrderEnforcing, PassiveEnvChecker), against raw
  ``mujoco.mj_step(model, data, nstep=frame_skip)`` calls per second on the same model with a
  fresh ``MjData``, replaying the exact ``ctrl`` sequence (and episode starts) the env produced,
  so the raw loop integrates the same trajectory (same contacts, same solver work).
  Goal: ratio >= 0.85.
* ``pixels64_make``: ``gym.make(id, obs_mode="pixels")`` (64x64 RGB) steps per second against raw
  ``mujoco.Renderer`` (64x64, shadows and reflections off) ``update_scene`` + ``render`` frames
  per second on the same model, camera and states (the states the env visited, restored
  untimed). Goal: ratio >= 0.8 and >= 150 env steps/s.
* ``pixels64_make_vs_physics+render`` (information only): the same env rate against the
  combined raw cost of one control step's physics plus one frame, ``1 / (1/physics + 1/render)``;
  its shortfall from 1 is the Python overhead in pixel mode.

Timings are interleaved (env, then its raw reference, ``--repeats`` times); rates are medians
over repeats and ``ratio`` is the median of the per-repeat ratios (env rate / the reference rate
timed right after it), which cancels slow drift of the machine's speed. Nothing here asserts a
time: ``meets_goal`` is reported, not enforced (``--check`` makes the exit code reflect it).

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
STATE_GOAL = 0.85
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
    "ratio_min",
    "ratio_max",
    "steps",
    "repeats",
    "gl_backend",
    "cpu_model",
    "python",
    "loadavg_1min",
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


# --------------------------------------------------------------------------- recording
@dataclass
class Trace:
    """What one env run did, so that raw MuJoCo can redo exactly the same work."""

    actions: list[np.ndarray]
    ctrls: np.ndarray = field(default=None)  # (n, nu): ctrl in force during step i's physics
    segments: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # (start, stop, state at start)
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
    """Run ``env`` once (untimed, also the warm-up) and record ctrl, episode starts and states."""
    u = env.unwrapped
    model, data = u.model, u.data
    n = len(actions)
    ctrls = np.empty((n, model.nu))
    states = np.empty((n, mujoco.mj_stateSize(model, STATE_SPEC))) if keep_states else None
    segments: list[tuple[int, int, np.ndarray]] = []
    env.reset(seed=seed)
    start, start_state = 0, get_state(model, data)
    for i, a in enumerate(actions):
        _, _, terminated, truncated, _ = env.step(a)
        ctrls[i] = data.ctrl
        if states is not None:
            states[i] = get_state(model, data)
        if terminated or truncated:
            segments.append((start, i + 1, start_state))
            env.reset()
            start, start_state = i + 1, get_state(model, data)
    segments.append((start, n, start_state))
    return Trace(actions, ctrls, segments, states, data.qpos.copy())


# --------------------------------------------------------------------------- timed loops
def time_env(env: gym.Env, actions: list[np.ndarray], seed: int) -> float:
    """env.step per second; the same seed and actions as :func:`record`, so the same trajectory."""
    env.reset(seed=seed)
    step, reset = env.step, env.reset
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = step(a)
        if terminated or truncated:
            reset()
    return len(actions) / (time.perf_counter() - t0)


def time_raw_physics(model: mujoco.MjModel, trace: Trace, frame_skip: int, check: bool = False) -> float:
    """Raw ``mj_step(nstep=frame_skip)`` calls per second replaying the trace's ctrl sequence."""
    data = mujoco.MjData(model)
    mj_step, set_state = mujoco.mj_step, mujoco.mj_setState
    ctrl = data.ctrl
    t0 = time.perf_counter()
    for start, stop, s0 in trace.segments:
        set_state(model, data, s0, STATE_SPEC)
        for c in trace.ctrls[start:stop]:
            ctrl[:] = c
            mj_step(model, data, nstep=frame_skip)
    rate = len(trace.ctrls) / (time.perf_counter() - t0)
    if check and trace.final_qpos is not None:
        err = float(np.max(np.abs(data.qpos - trace.final_qpos)))
        if err > 1e-6:
            print(f"  note: raw replay ends {err:.2g} away from the env's final qpos (trajectories diverged)")
    return rate


class RawRenderer:
    """A plain mujoco.Renderer like the env's observation camera: shadows and reflections off."""

    def __init__(self, model: mujoco.MjModel, camera: str, width: int, height: int) -> None:
        self.model = model
        self.camera = camera
        self.data = mujoco.MjData(model)
        self.renderer = mujoco.Renderer(model, height=height, width=width)
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0

    def frames_per_s(self, states: np.ndarray) -> float:
        """update_scene + render per second over ``states`` (restoring each state is not timed)."""
        model, data, r, cam = self.model, self.data, self.renderer, self.camera
        perf = time.perf_counter
        total = 0.0
        for s in states:
            mujoco.mj_setState(model, data, s, STATE_SPEC)
            mujoco.mj_forward(model, data)
            t0 = perf()
            r.update_scene(data, camera=cam)
            r.render()
            total += perf() - t0
        return len(states) / total

    def close(self) -> None:
        self.renderer.close()


# --------------------------------------------------------------------------- results
@dataclass
class Result:
    env_id: str
    mode: str
    env_rates: list[float]
    ref_rates: list[float]
    reference: str
    goal: str
    meets: bool | None
    steps: int

    @property
    def ratios(self) -> list[float]:
        return [e / r for e, r in zip(self.env_rates, self.ref_rates)]

    @property
    def env_rate(self) -> float:
        return statistics.median(self.env_rates)

    @property
    def ref_rate(self) -> float:
        return statistics.median(self.ref_rates)

    @property
    def ratio(self) -> float:
        return statistics.median(self.ratios)


def state_results(env_id: str, steps: int, repeats: int, seed: int) -> list[Result]:
    made = gym.make(env_id)
    bare = made.unwrapped
    model, frame_skip = bare.model, int(bare.frame_skip)
    actions = sample_actions(made, steps, seed)
    variants = {"state_unwrapped": bare, "state_make": made}
    traces = {name: record(env, actions, seed, keep_states=False) for name, env in variants.items()}
    for trace in traces.values():
        time_raw_physics(model, trace, frame_skip, check=True)  # warm-up + replay sanity check
    env_rates: dict[str, list[float]] = {name: [] for name in variants}
    raw_rates: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(repeats):
        for name, env in variants.items():
            env_rates[name].append(time_env(env, actions, seed))
            raw_rates[name].append(time_raw_physics(model, traces[name], frame_skip))
    made.close()
    out = []
    for name in variants:
        res = Result(env_id, name, env_rates[name], raw_rates[name], f"mj_step(nstep={frame_skip})", f">={STATE_GOAL}", None, steps)
        res.meets = res.ratio >= STATE_GOAL
        out.append(res)
    return out


def pixel_results(env_id: str, steps: int, repeats: int, seed: int) -> list[Result]:
    env = gym.make(env_id, obs_mode="pixels", width=PIXEL_SIZE, height=PIXEL_SIZE)
    u = env.unwrapped
    model, frame_skip = u.model, int(u.frame_skip)
    actions = sample_actions(env, steps, seed)
    trace = record(env, actions, seed, keep_states=True)  # also creates the env's GL context
    obs = env.reset(seed=seed)[0]
    if getattr(obs, "shape", None) != (PIXEL_SIZE, PIXEL_SIZE, 3):
        raise RuntimeError(f"{env_id}: pixel obs has shape {getattr(obs, 'shape', type(obs))}, expected 64x64x3")
    raw = RawRenderer(model, u.camera, PIXEL_SIZE, PIXEL_SIZE)
    raw.frames_per_s(trace.states[: min(50, steps)])  # warm-up (shader JIT on llvmpipe)
    env_rates, render_rates, combined_rates = [], [], []
    for _ in range(repeats):
        env_rates.append(time_env(env, actions, seed))
        render = raw.frames_per_s(trace.states)
        physics = time_raw_physics(model, trace, frame_skip)
        render_rates.append(render)
        combined_rates.append(1.0 / (1.0 / render + 1.0 / physics))
    raw.close()
    env.close()
    main = Result(
        env_id,
        f"pixels{PIXEL_SIZE}_make",
        env_rates,
        render_rates,
        f"Renderer {PIXEL_SIZE}x{PIXEL_SIZE} update_scene+render",
        f">={PIXEL_GOAL} and >={PIXEL_MIN_RATE:g}/s",
        None,
        steps,
    )
    main.meets = main.ratio >= PIXEL_GOAL and main.env_rate >= PIXEL_MIN_RATE
    info = Result(
        env_id,
        f"pixels{PIXEL_SIZE}_make_vs_physics+render",
        env_rates,
        combined_rates,
        f"1/(1/mj_step(nstep={frame_skip}) + 1/render)",
        "",
        None,
        steps,
    )
    return [main, info]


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
        "ratio_min": f"{min(res.ratios):.3f}",
        "ratio_max": f"{max(res.ratios):.3f}",
        "steps": str(res.steps),
        "repeats": str(len(res.ratios)),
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
            print(f"{r.env_id:24} {r.mode:36} {r.env_rate:9.1f} {r.ref_rate:9.1f} {r.ratio:6.3f} {r.goal} {r.meets}")
        return
    table = Table(title=title)
    for col, kw in (
        ("env_id", {}),
        ("mode", {}),
        ("env steps/s", {"justify": "right"}),
        ("reference/s", {"justify": "right"}),
        ("reference", {}),
        ("ratio (min-max)", {"justify": "right"}),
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
            f"{r.ratio:.3f} ({min(r.ratios):.2f}-{max(r.ratios):.2f})",
            r.goal or "(info)",
            meets,
        )
    console = Console() if sys.stdout.isatty() else Console(width=150)
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600, help="env steps per timed state-obs pass (default 600)")
    parser.add_argument("--pixel-steps", type=int, default=None, help="env steps per timed pixel pass (default steps/6, at least 50)")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved env/reference repeats; medians are reported (default 5)")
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
    if not modes <= {"state", "pixels"}:
        parser.error(f"--modes takes state and/or pixels, got {args.modes!r}")
    if args.steps < 10 or args.repeats < 1:
        parser.error("--steps must be >= 10 and --repeats >= 1")
    pixel_steps = args.pixel_steps or max(50, args.steps // 6)

    meta: dict[str, str | int] = {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "mujoco_version": mujoco.__version__,
        "cpu_count": cpu_count(),
        "gl_backend": os.environ.get("MUJOCO_GL", ""),
        "cpu_model": cpu_model(),
        "python": platform.python_version(),
        "loadavg_1min": f"{os.getloadavg()[0]:.2f}",  # other work on the machine makes ratios noisy
    }
    results: list[Result] = []
    t_start = time.perf_counter()
    for env_id in env_ids:
        if "state" in modes:
            print(f"{env_id}: state obs, {args.repeats} x {args.steps} steps ...", flush=True)
            results += state_results(env_id, args.steps, args.repeats, args.seed)
        if "pixels" in modes:
            print(f"{env_id}: pixels {PIXEL_SIZE}x{PIXEL_SIZE}, {args.repeats} x {pixel_steps} steps ...", flush=True)
            results += pixel_results(env_id, pixel_steps, args.repeats, args.seed)
    print(f"done in {time.perf_counter() - t_start:.0f} s")

    print_table(results, meta)
    write_csv(args.out, [csv_row(r, meta) for r in results], append=not args.overwrite)
    print(f"wrote {args.out}")
    if args.check and any(r.meets is False for r in results):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
