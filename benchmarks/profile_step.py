#!/usr/bin/env python
"""Where a state-obs ``env.step`` spends its time beyond ``mj_step``, in microseconds per step.

For each env (default: all of ``stagegym.env_ids()``) this runs the unwrapped state-obs env with
seeded random actions three ways:

1. clean: ``env.step`` time with only the MuJoCo stepping calls timed (best of 3 runs);
   and the same steps' physics run back to back (the env's ``_simulate`` with the recorded controls and
   nothing between the steps): the physics takes longer inside ``env.step`` than back to back, because the
   Python between the steps evicts what it had cached, which bounds ``env.step`` / raw physics below 1 even
   with no Python at all;
2. instrumented: the env's step hooks (``_check_action``, ``_apply_action``, ``_get_obs``, ...)
   and a few hot library calls (``mujoco.mj_step``, ``np.linalg.pinv``, ``np.isin``, ...) are
   wrapped in timers; each row is the inclusive time per env step (a nested row's time is also
   inside its parent's). Each timer costs about ``wrapper_us`` per call on top;
3. optionally (``--cprofile``) under cProfile, printing the top functions by own time.

Instrumenting patches module attributes (``mujoco.mj_step``, ``np.cross``...) for this process
only; nothing in stagegym is modified. Run: ``.venv/bin/python benchmarks/profile_step.py``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import time
from collections.abc import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import stagegym  # noqa: E402

#: hooks called by StageEnv.step, in call order (top level: these should add up to the step)
TOP_HOOKS = (
    "_check_action",
    "_apply_action",
    "mujoco.mj_step",
    "mujoco.mj_step1",
    "mujoco.mj_step2",
    "mujoco.mj_forward",
    "_physics_diverged",
    "_after_physics",
    "_stage_predicate",
    "_compute_potential",
    "_get_obs",
    "_info",
)
#: the MuJoCo stepping calls (an env may split the last step into mj_step1/mj_step2)
PHYSICS = ("mujoco.mj_step", "mujoco.mj_step1", "mujoco.mj_step2")
#: calls nested inside the hooks above (their time is already counted in a parent)
NESTED = (
    "arm.apply",
    "arm.obs_into",
    "mujoco.mj_jacSite",
    "np.cross",
    "np.linalg.solve",
    "np.linalg.pinv",
    "np.stack",
    "_stage_progress",
    "_grasped",
    "_touching",
    "np.isin",
    "_mask",
    "_state_obs",
    "_task_obs",
)


class Timer:
    active = False  # only time calls made inside env.step

    def __init__(self, name: str, fn: Callable) -> None:
        self.name, self.fn = name, fn
        self.ns = 0
        self.calls = 0

    def __call__(self, *args, **kwargs):
        if not Timer.active:
            return self.fn(*args, **kwargs)
        t0 = time.perf_counter_ns()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.ns += time.perf_counter_ns() - t0
            self.calls += 1


def _resolve(env, name: str):
    """(owner object, attribute) for a dotted hook name, or None when the env has no such hook."""
    modules = {"mujoco": mujoco, "np": np, "np.linalg": np.linalg}
    owner_name, _, attr = name.rpartition(".")
    if owner_name in modules:
        owner = modules[owner_name]
    elif owner_name == "arm":
        owner = getattr(env, "arm", None)
    else:
        owner = env
    if owner is None or not hasattr(owner, attr):
        return None
    return owner, attr


def instrument(env, names: tuple[str, ...]) -> tuple[list[Timer], Callable[[], None]]:
    timers, undo = [], []
    for name in names:
        found = _resolve(env, name)
        if found is None:
            continue
        owner, attr = found
        original = getattr(owner, attr)
        timer = Timer(name, original)
        setattr(owner, attr, timer)
        timers.append(timer)
        if isinstance(owner, type(mujoco)):  # module attribute: restore the original
            undo.append(lambda o=owner, a=attr, f=original: setattr(o, a, f))
        else:  # instance attribute shadowing the class's method: drop it
            undo.append(lambda o=owner, a=attr: delattr(o, a))
    return timers, lambda: [u() for u in reversed(undo)]


def run(env, actions, seed: int) -> float:
    """Seconds per step; resets (rare without a TimeLimit) are not timed."""
    env.reset(seed=seed)
    total = 0.0
    for a in actions:
        Timer.active = True
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(a)
        total += time.perf_counter() - t0
        Timer.active = False
        if terminated or truncated:
            env.reset()
    return total / len(actions)


def back_to_back_physics(env, actions, seed: int) -> float:
    """Seconds per step of the same steps' physics (the env's own ``_simulate``, the same controls, the same
    episode starts) run back to back with nothing but the control write between them: what the physics costs
    with warm caches, against its time inside ``env.step``, where the Python of the step runs in between."""
    env.reset(seed=seed)
    episodes: list[tuple[np.ndarray, list[np.ndarray]]] = [(env.get_state(), [])]
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        episodes[-1][1].append(env.data.ctrl.copy())
        if terminated or truncated:
            env.reset()
            episodes.append((env.get_state(), []))
    total, d = 0.0, env.data
    for start, ctrls in episodes:
        env.set_state(start)
        for c in ctrls:
            d.ctrl[:] = c
            t0 = time.perf_counter()
            env._simulate()
            total += time.perf_counter() - t0
    env.reset(seed=seed)
    return total / len(actions)


def wrapper_overhead_us() -> float:
    t = Timer("noop", lambda: None)
    Timer.active = True
    n = 200_000
    t0 = time.perf_counter()
    for _ in range(n):
        t()
    dt = time.perf_counter() - t0
    Timer.active = False
    t0 = time.perf_counter()
    f = t.fn
    for _ in range(n):
        f()
    return (dt - (time.perf_counter() - t0)) / n * 1e6


def profile_env(env_id: str, steps: int, seed: int, use_cprofile: bool, top: int) -> None:
    env = gym.make(env_id).unwrapped
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    run(env, actions[: min(200, steps)], seed)  # warm-up

    # step time and the physics inside it (only the MuJoCo stepping calls timed), best of 3 runs
    best = None
    for _ in range(3):
        timers, undo = instrument(env, PHYSICS)
        step_s = run(env, actions, seed)
        undo()
        physics_s = sum(t.ns for t in timers) / 1e9 / steps
        if best is None or step_s < best[0]:
            best = (step_s, physics_s)
    clean, mj_step_us = best[0] * 1e6, best[1] * 1e6
    warm_us = min(back_to_back_physics(env, actions, seed) for _ in range(3)) * 1e6

    top_names, nested_names = list(TOP_HOOKS), list(NESTED)
    if hasattr(env, "_simulate"):  # physics wrapped in a hook of its own: its MuJoCo calls are nested
        physics_calls = [n for n in top_names if n.startswith("mujoco.")]
        top_names = [n for n in top_names if n not in physics_calls]
        top_names.insert(2, "_simulate")
        nested_names = physics_calls + nested_names
    timers, undo = instrument(env, tuple(top_names + nested_names))
    instrumented = run(env, actions, seed) * 1e6
    undo()
    over = wrapper_overhead_us()

    print(f"\n== {env_id}: unwrapped state-obs step, {steps} seeded random actions, frame_skip={env.frame_skip}")
    print(f"clean env.step         {clean:8.1f} us/step  ({1e6 / clean:.0f} steps/s)")
    print(f"  of which physics     {mj_step_us:8.1f} us/step  (mj_step/mj_step1/mj_step2; physics/step = {mj_step_us / clean:.3f})")
    print(f"  overhead beyond it   {clean - mj_step_us:8.1f} us/step")
    print(f"the same physics back to back {warm_us:8.1f} us/step  (nothing between the steps; inside env.step it takes "
          f"{100 * (mj_step_us / warm_us - 1):+.1f} %: the step's Python evicts what the physics had cached;\n"
          f"  so env.step / raw physics is at most {warm_us / mj_step_us:.3f} even with no Python at all, and {warm_us / clean:.3f} as it is)")
    print(f"instrumented env.step  {instrumented:8.1f} us/step  (timer cost ~{over:.2f} us/call)")
    print(f"{'hook':28} {'calls/step':>10} {'us/step':>9} {'% of clean step':>16}")
    top_sum = 0.0
    for t in timers:
        if t.calls == 0:
            continue
        us = t.ns / 1e3 / steps - over * t.calls / steps
        nested = t.name in nested_names
        if not nested:
            top_sum += us
        label = ("    " if nested else "") + t.name
        print(f"{label:28} {t.calls / steps:10.2f} {us:9.1f} {100 * us / clean:15.1f}%")
    print(f"{'step body itself (rest)':28} {'':10} {instrumented - top_sum:9.1f}   (stage property, reward, flags; incl. timer cost)")

    if use_cprofile:
        prof = cProfile.Profile()
        prof.enable()
        run(env, actions, seed)
        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
        print(f"-- cProfile, top {top} by own time (cProfile inflates small Python calls):")
        print("\n".join(line for line in buf.getvalue().splitlines() if line.strip())[:10000])
    env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", action="append", dest="env_ids", metavar="ID", help="only this env id (repeatable)")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cprofile", action="store_true", help="also print a cProfile top list")
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()
    for env_id in args.env_ids or stagegym.env_ids():
        profile_env(env_id, args.steps, args.seed, args.cprofile, args.top)


if __name__ == "__main__":
    main()
