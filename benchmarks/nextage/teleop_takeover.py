#!/usr/bin/env python
"""Teleop-replay with takeover demonstrations (DAgger-style), chosen on the selection seeds.

Start from ``--base``, a model ``teleop_table3.py`` fitted on the operator's demonstrations (``--demos``). Each
round records ``--episodes`` takeover demonstrations on the trained cloths (seeds from ``--seed`` on, apart
from the demonstrations' and every test seed): the current model generates the motion alone for a number of
steps drawn from ``--switch LO,HI``, then the scripted operator takes over from there
(:mod:`stagegym.wrappers.teleop.takeover`); only successful episodes are kept. The TDNN is then refitted on
the base's DCAE over the demonstrations and every round's takeovers, the model's own steps masked as
targets. The next round's takeovers are driven by the refitted model.

The result is judged like ``teleop_select.py``'s variants: online generation alone (``P = 0``) on the
selection seeds (``--test-seed``, 50000+), ``--trials`` per cloth type, appended to ``teleop_selection.jsonl``.
``teleop_table3.py --takeover N --takeover-rounds R`` measures the same model on the test seeds.

Run: ``.venv/bin/python benchmarks/nextage/teleop_takeover.py --base runs/teleop_table3/teleop_normal_70_noise-0.15.zip``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

ENV_ID = "stagegym/ClothFold-v0"
SWITCH = (10, 120)  #: steps the model drives before the operator takes over (a test trial's grasp ends near 25, the fold near 60-90)
TAKEOVER_SEED = 3000  #: first seed of the takeover episodes (demonstrations: 1000+; selection 50000+; test 60000+)


def takeover_stem(base: Path, episodes: int, rounds: int, switch: tuple[int, int], noise: float, seed_tag: str = "") -> str:
    """File stem of a round's takeovers or of its model; ``seed_tag`` names a TDNN seed other than the base's."""
    stem = f"{base.stem}_takeover-{episodes}x{rounds}_switch-{switch[0]}-{switch[1]}" + ("" if noise == 0.15 else f"_n{noise:g}")
    return stem + seed_tag


def fit_takeover(base_path: Path, demos_path: Path, data_dir: Path, *, episodes: int, rounds: int = 1, switch: tuple[int, int] = SWITCH,
                 noise: float = 0.15, seed: int = TAKEOVER_SEED, tdnn_seed: int | None = None, log=print):  # fmt: skip
    """The takeover model of ``rounds`` rounds (each cached: its takeovers' dataset and spans, its model), and its path.

    ``tdnn_seed``: the refitted TDNN's seed (default: the base config's); the takeovers of round 1 are driven by
    the base model whatever it is, so models of several TDNN seeds share them (later rounds are each seed's own)."""
    from stagegym.data import load
    from stagegym.data.collect import collect
    from stagegym.wrappers.teleop import TeleopModel
    from stagegym.wrappers.teleop.takeover import merge_takeovers, takeover_driver

    base = TeleopModel.load(base_path)
    tdnn_seed = base.config.seed if tdnn_seed is None else int(tdnn_seed)
    seed_tag = "" if tdnn_seed == base.config.seed else f"_seed-{tdnn_seed}"
    demos = load(demos_path).expert()
    model, path = base, base_path
    sets, spans = [], []
    for r in range(1, rounds + 1):
        # round 1 is driven by the base model (shared by every TDNN seed), later rounds by this seed's model
        data = data_dir / f"{takeover_stem(base_path, episodes, r, switch, noise, seed_tag if r > 1 else '')}.h5"
        spans_path = data.with_suffix(".spans.json")
        if not data.exists() or not spans_path.exists() or len(load(data)) != episodes:
            made: list = []
            written: dict[int, tuple[int, int]] = {}
            t0 = time.perf_counter()
            stats = collect(ENV_ID, episodes, 0, data, seed=seed + 1000 * (r - 1), noise=noise, progress=False, env_kwargs={"cloth": "trained"},
                            overwrite=True, driver=takeover_driver(model, switch, noise=noise, seed=seed + r, made=made),
                            on_episode=lambda pos, ep: written.__setitem__(pos, made[-1].mistake_span))  # fmt: skip
            spans_path.write_text(json.dumps({str(k): list(v) for k, v in written.items()}))
            log(f"round {r}: {episodes} takeovers recorded in {time.perf_counter() - t0:.0f} s ({stats.expert_failures} failed, redone)")
        ds = load(data).expert()
        got = json.loads(spans_path.read_text())
        sets.append(ds)
        spans.append([tuple(got[str(i)]) for i in range(len(ds))])
        path = data_dir / f"{takeover_stem(base_path, episodes, r, switch, noise, seed_tag)}.zip"
        if path.exists():
            model = TeleopModel.load(path)
            continue
        merged, weights = merge_takeovers(demos, list(zip(sets, spans)))
        t0 = time.perf_counter()
        model = TeleopModel(dataclasses.replace(base.config, seed=tdnn_seed)).fit(merged, dcae_from=base, row_weights=weights)
        seconds = time.perf_counter() - t0
        model.save(path)
        fit = {"tdnn_fit_seconds": seconds, "tdnn_loss": model.losses["tdnn"][-1], "dcae_from": str(base_path), "episodes": len(merged),
               "masked_rows": int((weights == 0).sum()), "rows": int(len(weights))}  # fmt: skip
        path.with_suffix(".fit.json").write_text(json.dumps(fit))
        log(f"round {r}: TDNN refitted on {len(merged)} episodes ({fit['masked_rows']} of {fit['rows']} rows masked) in {seconds:.0f} s")
    return model, path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default="runs/teleop_table3/teleop_normal_70_noise-0.15.zip")
    ap.add_argument("--demos", default="runs/teleop_table3/demos70_s1000_n0.15.h5")
    ap.add_argument("--episodes", type=int, default=35, help="takeover demonstrations per round")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--switch", default=f"{SWITCH[0]},{SWITCH[1]}", help="LO,HI: the model drives a uniform number of steps in this range")
    ap.add_argument("--noise", type=float, default=0.15, help="the operator's action noise after the takeover")
    ap.add_argument("--seed", type=int, default=TAKEOVER_SEED, help="first seed of the takeover episodes")
    ap.add_argument("--tdnn-seed", type=int, default=None, help="the refitted TDNN's seed (default: the base config's)")
    ap.add_argument("--test-seed", type=int, default=50_000)
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--data-dir", default=None, help="default: the base model's folder")
    ap.add_argument("--out", default=str(HERE / "teleop_selection.jsonl"))
    args = ap.parse_args()
    if args.test_seed >= 60_000:
        raise SystemExit("teleop_takeover chooses on the selection seeds; the test seeds 60000+ are teleop_table3.py's")
    import torch

    from teleop_select import judge_on_selection

    torch.set_num_threads(1)
    switch = tuple(int(x) for x in args.switch.split(","))
    base = Path(args.base)
    data_dir = Path(args.data_dir) if args.data_dir else base.parent
    model, path = fit_takeover(base, Path(args.demos), data_dir, episodes=args.episodes, rounds=args.rounds, switch=switch, noise=args.noise,
                               seed=args.seed, tdnn_seed=args.tdnn_seed, log=lambda m: print(m, flush=True))  # fmt: skip
    label = f"{base.parent.name}/{base.stem} + {args.episodes} takeovers x {args.rounds} rounds (switch {switch[0]}-{switch[1]}, noise {args.noise:g}; TDNN refitted on its DCAE"
    label += ")" if args.tdnn_seed is None else f", TDNN seed {args.tdnn_seed})"
    score = judge_on_selection(model, label, path, Path(args.out), args.test_seed, args.trials)
    print(f"{label}: grabbed+folded trained {score['trained']}/{3 * args.trials}, untrained {score['untrained']}/{3 * args.trials}", flush=True)


if __name__ == "__main__":
    main()
