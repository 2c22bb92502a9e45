#!/usr/bin/env python
"""Kit Assembly stage accuracy (issue 8): which views, HOG settings and classifier settings move the
per-step stage accuracy of the stage-terminal reward, chosen on selection seeds, reported on the benchmark's.

Datasets (made with :func:`stagegym.data.collect` if missing, in ``--data-dir``): training (20 expert +
10 negative episodes, seeds from 0, as ``reward_quality.py``), selection (12 + 12, seeds from 5000) and
the benchmark's held-out set (12 + 12, seeds from 1000), each plus the noisy-expert ladder of
:func:`stagegym.wrappers.quality.noisy_expert_episodes` (noise 0.3 and 1.0, 3 episodes each), whose
frames count as in the benchmark. Each is recorded twice with the same seeds: from the desk camera
(``desk_*``, the benchmark's) and from the wrist camera (``wrist_*``); the runs are checked to be the
same episodes (seeds, lengths, states).

The wrist camera as shipped (``envs_xml/abb/yumi_arm.xml``, ``xyaxes="-1 0 0 0 -0.5 0.866"``) looks
back along the arm, away from the jaws: its frames are black (the fast observation renderer has no
skybox) in almost every step. For this experiment only, ``--wrist-fix`` (on by default) re-aims it at
the jaws in the compiled model of this process (``xyaxes="-1 0 0 0 0.866 -0.5"``); the env files are
untouched, so a wrist model of this script cannot run in an env yet.

A cell is a view (``desk``, ``wrist``, ``desk+wrist``: HOG of each camera side by side; ``+p``: the arm's
own state terms, as ``proprio=True``; ``desk*p``: one classifier on each factor, their probabilities
fused as ``proprio_head=True`` does), optional HOG options (``desk|{"orientations": 12}``) and a stage
classifier with its :class:`StageTerminalConfig` fields (``rf``, ``knn:{"knn_neighbors": 40}``). Its
score is the stage accuracy of the classifier's argmax per frame, which is the live stage of the
default config (no smoothing, no stage-order filter; ``reward_quality.py`` measures the same cells
live, and the numbers agree), on all frames of the split and per episode kind; with ``--confusion`` the
stage confusion matrices too.

Run: ``.venv/bin/python benchmarks/reward_quality_kit.py --split val --cells 'desk;desk+wrist' --classifiers 'knn;svm;rf'``
(each cell 5-90 s on 2 cores, the collections ~5 min once).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ENV = "stagegym/KitAssembly-v0"
CAMERAS = {"desk": None, "wrist": "yumi/wrist_cam"}
SEEDS = {"train": 0, "val": 5000, "heldout": 1000}
#: the wrist camera's orientation in its gripper body aimed at the jaws (the shipped one, "-1 0 0 0 -0.5 0.866", looks away)
WRIST_XYAXES = ((-1.0, 0.0, 0.0), (0.0, 0.866, -0.5))


def aim_wrist_camera() -> None:
    """Re-aim ``yumi/wrist_cam`` in every ABB desk model this process builds (experiment only)."""
    import mujoco

    import stagegym  # noqa: F401  (sets MUJOCO_GL before anything renders)
    from stagegym.envs.abb.base import AbbDeskEnv

    x, y = (np.asarray(v, dtype=float) for v in WRIST_XYAXES)
    y /= np.linalg.norm(y)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([x, y, np.cross(x, y)], 1).ravel())
    build = AbbDeskEnv._build_model

    def patched(self):
        model = build(self)
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "yumi/wrist_cam")
        if cam >= 0:
            model.cam_quat[cam] = quat
        return model

    AbbDeskEnv._build_model = patched


def datasets(data_dir: Path, split: str, cams: list[str]) -> dict[str, tuple[list, list]]:
    """Per camera: (training episodes, ``split`` episodes + its ladder), recorded if missing."""
    from stagegym.data import DatasetWriter, collect, load, read_seed_ranges
    from stagegym.wrappers.quality import noisy_expert_episodes

    out = {}
    for cam in cams:
        train = data_dir / f"{cam}_train.h5"
        if not train.exists():
            collect(ENV, 20, 10, train, seed=SEEDS["train"], camera=CAMERAS[cam], progress=False)
        path = data_dir / f"{cam}_{split}.h5"
        if not path.exists():
            collect(ENV, 12, 12, path, seed=SEEDS[split], camera=CAMERAS[cam], exclude_seeds=read_seed_ranges(train), progress=False)
        ladder = data_dir / f"{cam}_{split}_ladder.h5"  # the project's dataset format: loading it runs no code
        if not ladder.exists():
            held = load(path)
            with DatasetWriter(ladder, held.meta) as writer:
                for ep in noisy_expert_episodes(held, (0.3, 1.0), 3, avoid=load(train).seed_ranges):
                    writer.write(ep)
        out[cam] = (list(load(train).episodes), list(load(path).episodes) + list(load(ladder).episodes))
    first = out[cams[0]]
    for cam in cams[1:]:
        for part in (0, 1):
            for a, b in zip(first[part], out[cam][part], strict=True):
                if a.seed != b.seed or a.num_frames != b.num_frames or not np.allclose(a.state, b.state, atol=1e-4):
                    raise SystemExit(f"{cams[0]} and {cam} recordings of seed {a.seed} differ: the views are not of the same episodes")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-dir", type=Path, default=Path("runs/reward_quality_kit"))
    ap.add_argument("--split", choices=("val", "heldout"), default="val", help="val: selection seeds (5000+); heldout: the benchmark's (1000+)")
    ap.add_argument("--cells", default="desk;desk+wrist", help="';'-separated views, each VIEW[|HOG options JSON]")
    ap.add_argument("--classifiers", default="knn;svm;rf", help="';'-separated KIND[:StageTerminalConfig fields JSON]")
    ap.add_argument("--no-wrist-fix", dest="wrist_fix", action="store_false", help="record the wrist camera as shipped")
    ap.add_argument("--confusion", action="store_true")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "reward_quality_kit.jsonl")
    args = ap.parse_args()

    import torch

    from stagegym.envs.registry import proprio_dim
    from stagegym.wrappers.features import make_feature
    from stagegym.wrappers.stage_terminal import StageTerminalConfig
    from stagegym.wrappers.stage_terminal.heads import ClassifierHead
    from stagegym.wrappers.stage_terminal.model import fuse_probabilities

    torch.set_num_threads(1)
    if args.wrist_fix:
        aim_wrist_camera()
    cells = args.cells.split(";")
    cams = [c for c in CAMERAS if any(c in cell.split("|")[0].replace("*", "+").split("+") for cell in cells)]
    args.data_dir.mkdir(parents=True, exist_ok=True)
    eps = datasets(args.data_dir, args.split, cams)
    ref = eps[cams[0]]
    from stagegym.data import load

    meta = load(args.data_dir / f"{cams[0]}_train.h5").meta
    stages, names, pdim = meta.num_stages, meta.stage_names, proprio_dim(meta.env_id)

    def labels(episodes):
        y = np.concatenate([np.minimum(e.stage, stages - 1) for e in episodes])
        kind = np.concatenate([[e.kind if e.kind != "expert" else f"expert@{e.noise:g}"] * e.num_frames for e in episodes])
        state = np.concatenate([e.state[:, :pdim] for e in episodes]).astype(np.float32)
        return y, kind, state

    (y_tr, _, s_tr), (y_te, kind_te, s_te) = labels(ref[0]), labels(ref[1])
    cache: dict = {}

    def hog(cam: str, part: int, options: dict) -> np.ndarray:
        key = (cam, part, json.dumps(options, sort_keys=True))
        if key not in cache:
            feature = make_feature("hog", **options)
            cache[key] = np.concatenate([feature.transform({"pixels": e.pixels}) for e in eps[cam][part]]).astype(np.float32)
        return cache[key]

    def features(cell: str, part: int) -> np.ndarray:
        view, _, opts = cell.partition("|")
        options = json.loads(opts) if opts else {}
        return np.concatenate([(s_tr if part == 0 else s_te) if tok == "p" else hog(tok, part, options) for tok in view.split("+")], axis=1)

    for cell in cells:
        view, _, opts = cell.partition("|")
        # "desk*p": one classifier per factor, their probabilities fused as proprio_head does
        factors = [f"{part}|{opts}" if opts else part for part in view.split("*")]
        xs = [(features(f, 0), features(f, 1)) for f in factors]
        for spec in args.classifiers.split(";"):
            kind, _, opts = spec.partition(":")
            options = json.loads(opts) if opts else {}
            t0 = time.perf_counter()
            probs = []
            for x_tr, x_te in xs:
                head = ClassifierHead.fit(kind, x_tr, y_tr, stages, StageTerminalConfig(classifier=kind, **options))
                probs.append(head.predict_proba(x_te))
            p = probs[0]
            for q in probs[1:]:
                p = fuse_probabilities(p, q)
            pred = p.argmax(1)
            ok = pred == y_te
            per_kind = {k: float(ok[kind_te == k].mean()) for k in dict.fromkeys(kind_te)}
            row = {"split": args.split, "cell": cell, "classifier": spec, "wrist_fix": args.wrist_fix, "stage_accuracy": float(ok.mean()),
                   "per_kind": per_kind, "frames": int(len(ok)), "dim": int(sum(x[0].shape[1] for x in xs)), "seconds": time.perf_counter() - t0}  # fmt: skip
            if args.confusion:
                conf = np.zeros((stages, stages), dtype=int)
                np.add.at(conf, (y_te, pred), 1)
                row["confusion"] = conf.tolist()
                row["stage_names"] = list(names)
            with args.out.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(f"{args.split} {cell:32s} {spec:26s} acc {ok.mean():.3f}  " + " ".join(f"{k} {v:.2f}" for k, v in per_kind.items()), flush=True)


if __name__ == "__main__":
    main()
