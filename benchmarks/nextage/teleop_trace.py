#!/usr/bin/env python
"""Per-step trace of teleop-replay online generation (P = 0) on Cloth Fold, for reading failures: every third
step, which hand holds cloth (R/L), each hand's fingertip height over the sheet (cm), the fold gap (the nearest
corner pair's distance over the diagonal; a fold needs <= 0.2) and each hand's finger opening (mm).

Run: ``.venv/bin/python benchmarks/nextage/teleop_trace.py runs/teleop_table3/teleop_normal_70_noise-0.15.zip F:50202 D:50003``
"""

from __future__ import annotations

import sys


def main() -> None:
    import gymnasium as gym
    import torch

    import stagegym  # noqa: F401
    from stagegym.envs.nextage.cloth import SHEET_Z
    from stagegym.wrappers.teleop import TeleopModel, TeleopPolicy

    torch.set_num_threads(1)
    model = TeleopModel.load(sys.argv[1])
    for spec in sys.argv[2:]:
        cloth, seed = spec.split(":")
        env = gym.make("stagegym/ClothFold-v0", cloth=cloth, obs_mode="pixels+state")
        obs, info = env.reset(seed=int(seed))
        u, policy, out = env.unwrapped, TeleopPolicy(env, model), []
        for t in range(1, 251):
            obs, _, term, trunc, info = env.step(policy(obs))
            q = u.motor_signals()
            held = "".join(name if len(u.held_vertices(k)) else "." for k, name in enumerate("RL"))
            z = [(u.tcp(k)[2] - SHEET_Z) * 100 for k in range(2)]
            if t % 3 == 0 or term or trunc:
                out.append(f"{t}:{held} z{z[0]:.0f}/{z[1]:.0f} g{u.fold_gap():.2f} o{q[12] * 1000:.0f}/{q[13] * 1000:.0f}")
            if term or trunc:
                break
        print(cloth, seed, "folded", info["folded"], "success", info["is_success"])
        print("  ".join(out))
        env.close()


if __name__ == "__main__":
    main()
