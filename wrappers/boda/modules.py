"""Fitting and applying BODA's three parts: the stage classifiers, the action module (Siamese network I)
and the environment-change module (Siamese network II). Each is a network plus the few numbers it is
judged with; :mod:`.files` stores them, :mod:`.model` composes them.

Decision rules (both thresholds are calibrated on the queries of calibration episodes the networks were
not trained on, at the middle of the range of thresholds with the best F1: thresholds calibrated on the
training queries sit on the edge of what the networks memorised, and held-out recall fell as the
training set grew):

* action: the distance of the observation's embedding to the *nearest* instruction image of the stage
  (instructions differ in where the objects are) is below ``threshold``;
* environment change: the comparator's mean probability over the stage's instruction changes that
  they show the same change as the observed one is above ``threshold`` (with ``grip``, a change is the
  workspace crops and the gripper's state terms at the stage's start and end; with ``stage_thresholds``,
  above the stage's own threshold).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from stagegym.wrappers.boda.nets import ActionNet, ChangeNet, StageNet, contrastive, crop_rows, seeded, shift, to_tensor, train
from stagegym.wrappers.boda.samples import Instructions, Queries


def calibrate(score: np.ndarray, label: np.ndarray, higher_is_match: bool) -> float:
    """The middle of the widest run of thresholds with the best F1 of ``score`` against ``label``."""
    s = np.asarray(score, np.float64) if higher_is_match else -np.asarray(score, np.float64)
    label = np.asarray(label, bool)
    cuts = np.unique(s)
    if len(cuts) == 1 or label.all() or not label.any():
        t = float(cuts[0])
        return t if higher_is_match else -t
    mids = (cuts[:-1] + cuts[1:]) / 2
    f1 = np.array([f1_score(label, s > m) for m in mids])
    best = np.flatnonzero(f1 >= f1.max() - 1e-9)
    t = float((mids[best[0]] + mids[best[-1]]) / 2)
    return t if higher_is_match else -t


def calibrate_per_stage(score: np.ndarray, label: np.ndarray, stage: np.ndarray, stages: int, pooled: float) -> np.ndarray:
    """One :func:`calibrate` threshold per stage (higher scores match) from that stage's queries; a stage whose
    queries are all of one label, or that has none, keeps ``pooled``."""
    label, stage = np.asarray(label, bool), np.asarray(stage)
    out = np.full(stages, float(pooled))
    for s in range(stages):
        mine = stage == s
        if label[mine].any() and not label[mine].all():
            out[s] = calibrate(np.asarray(score)[mine], label[mine], higher_is_match=True)
    return out


def f1_score(truth: np.ndarray, pred: np.ndarray) -> float:
    tp = float(np.sum(truth & pred))
    denom = float(np.sum(truth) + np.sum(pred))
    return 2 * tp / denom if denom else 1.0


def _batched(fn, x: torch.Tensor, batch: int = 512, extra: torch.Tensor | None = None) -> torch.Tensor:
    """``fn`` over ``x`` in batches (``extra``: a second input, batched alongside)."""
    call = (lambda a, b: fn(a)) if extra is None else fn  # noqa: E731
    with torch.inference_mode():
        if not len(x):
            return call(x, extra)
        return torch.cat([call(x[i : i + batch], None if extra is None else extra[i : i + batch]) for i in range(0, len(x), batch)])


# ---------------------------------------------------------------------------------------------- C_s
@dataclass
class StageClassifiers:
    """``C_s(o)`` for every stage (probabilities ``(N, S)``), from the frame (and the arm's state, if fitted with it)."""

    net: StageNet

    @classmethod
    def fit(cls, frames: np.ndarray, done: np.ndarray, *, steps: int, batch: int, lr: float, seed: int, max_seconds: float | None,
            balance: bool = True, states: np.ndarray | None = None) -> tuple[StageClassifiers, list[float]]:  # fmt: skip
        """Multi-label BCE on ``done[t, s]`` (the stage record of the training frames, or soft progress
        targets). ``balance``: positives weighted by each stage's negative/positive ratio (capped at 30), for
        binary records whose stage ends are rare frames; off for soft targets, where a weight would move the
        optimum above the target (``w y / (w y + 1 - y)``) and make ``C_s`` reach alpha early in the stage."""
        x = to_tensor(frames)
        y = torch.as_tensor(np.asarray(done, np.float32))
        s = None if states is None else torch.as_tensor(np.asarray(states, np.float32))
        net = seeded(seed, lambda: StageNet(y.shape[1], 0 if s is None else s.shape[1]))
        if s is not None:
            net.state_mean.copy_(s.mean(0))
            net.state_std.copy_(s.std(0).clamp(min=1e-3))  # a term that never moves is not blown up
        n = len(x)

        # stage ends are rare frames (a few per episode for the last stages): weigh positives up to balance
        pos = y.sum(0).clamp(min=1.0)
        pos_weight = ((n - pos) / pos).clamp(1.0, 30.0) if balance else None

        def step(rng: np.random.Generator) -> torch.Tensor:
            idx = torch.as_tensor(rng.integers(0, n, size=batch))
            logits = net(shift(x[idx], rng), None if s is None else s[idx])
            return torch.nn.functional.binary_cross_entropy_with_logits(logits, y[idx], pos_weight=pos_weight)

        losses = train(net, step, steps, lr, seed, max_seconds)
        return cls(net), losses

    def __call__(self, frames: np.ndarray, states: np.ndarray | None = None) -> np.ndarray:
        d = self.net.state_dim
        if d and (states is None or np.ndim(states) != 2 or np.shape(states) != (len(frames), d)):
            raise ValueError(f"these stage classifiers read {d} state terms per frame beside it; got {None if states is None else np.shape(states)} for {len(frames)} frames.")
        extra = torch.as_tensor(np.asarray(states, np.float32)) if d else None
        return torch.sigmoid(_batched(self.net, to_tensor(frames), extra=extra)).numpy().astype(np.float64)


# ---------------------------------------------------------------------------------------------- action
@dataclass
class ActionModule:
    """Siamese network I and the instruction embeddings ``prototypes[m, s]`` it compares against."""

    net: ActionNet
    prototypes: np.ndarray  # (M, S, dim) float32
    threshold: float

    @classmethod
    def fit(cls, inst: Instructions, q: Queries, calib: Queries, *, dim: int, margin: float, steps: int, batch: int, lr: float,
            seed: int, max_seconds: float | None) -> tuple[ActionModule, list[float]]:  # fmt: skip
        """Contrastive pairs (observation at a stage end or instruction image, instruction image of a
        stage): a match when the observation shows that stage's action done (its ``action_label``,
        or another instruction image of the same stage), a mismatch otherwise."""
        m, s_count = inst.end.shape[:2]
        ins = to_tensor(inst.end.reshape(m * s_count, *inst.end.shape[2:]))
        ins_stage = np.tile(np.arange(s_count), m)
        obs = to_tensor(q.frames[q.end])
        net = seeded(seed, lambda: ActionNet(dim))
        half = batch // 2

        def step(rng: np.random.Generator) -> torch.Tensor:
            # half: queries against an instruction of their stage (label) or of another stage (mismatch)
            qi = rng.integers(0, len(q), size=half)
            other = rng.random(half) < 0.3
            st = np.where(other, (q.stage[qi] + rng.integers(1, max(s_count, 2), size=half)) % s_count, q.stage[qi])
            same_q = q.action_label[qi] & ~other & (st == q.stage[qi])
            ii = rng.integers(0, m, size=half) * s_count + st
            # half: instruction against instruction (same stage close, different far)
            a = rng.integers(0, m * s_count, size=batch - half)
            b_stage = np.where(rng.random(batch - half) < 0.5, ins_stage[a], rng.integers(0, s_count, size=batch - half))
            b = rng.integers(0, m, size=batch - half) * s_count + b_stage
            x1 = torch.cat([obs[torch.as_tensor(qi)], ins[torch.as_tensor(a)]])
            x2 = torch.cat([ins[torch.as_tensor(ii)], ins[torch.as_tensor(b)]])
            same = torch.as_tensor(np.r_[same_q, ins_stage[a] == b_stage].astype(np.float32))
            return contrastive(net(shift(x1, rng)), net(shift(x2, rng)), same, margin)

        losses = train(net, step, steps, lr, seed, max_seconds)
        module = cls(net, np.zeros((m, s_count, dim), np.float32), 0.0)
        module.prototypes = _batched(net, ins).numpy().reshape(m, s_count, dim).astype(np.float32)
        d = module.distance(calib.frames[calib.end], calib.stage)
        module.threshold = calibrate(d, calib.action_label, higher_is_match=False)
        return module, losses

    def distance(self, frames: np.ndarray, stage: np.ndarray) -> np.ndarray:
        """Distance of each frame's embedding to the nearest instruction image of its stage."""
        z = _batched(self.net, to_tensor(frames)).numpy()
        protos = self.prototypes[:, np.asarray(stage, np.int64)]  # (M, N, dim)
        return np.linalg.norm(protos - z[None], axis=2).min(axis=0).astype(np.float64)

    def judge(self, frames: np.ndarray, stage: np.ndarray) -> np.ndarray:
        return self.distance(frames, stage) < self.threshold


# ---------------------------------------------------------------------------------------------- change
@dataclass
class ChangeModule:
    """Siamese network II, the workspace rows it reads, and the instruction changes ``prototypes[m, s]``."""

    net: ChangeNet
    prototypes: np.ndarray  # (M, S, dim) float32
    threshold: float
    top: int  # first image row of the workspace crop
    #: one threshold per stage (``BODAConfig.stage_thresholds``), or None: ``threshold`` for all
    stage_threshold: np.ndarray | None = None

    def crop(self, frames: np.ndarray) -> torch.Tensor:
        return to_tensor(np.asarray(frames)[:, self.top :])

    def _grip(self, grip: np.ndarray | None, n: int) -> torch.Tensor | None:
        if not self.net.grip:
            return None
        if grip is None or np.shape(grip) != (n, self.net.grip):
            raise ValueError(f"this BODA model's change module reads {self.net.grip} gripper state terms per frame; got {None if grip is None else np.shape(grip)} for {n} frames.")
        return torch.as_tensor(np.asarray(grip, np.float32))

    @classmethod
    def fit(cls, inst: Instructions, q: Queries, calib: Queries, *, dim: int, margin: float, crop_top: float, steps: int, batch: int,
            lr: float, seed: int, max_seconds: float | None, per_stage: bool = False) -> tuple[ChangeModule, list[float]]:  # fmt: skip
        """Pairs (an instruction change of stage ``s``, an observed change): BCE on the comparator and the
        contrastive loss on the two change embeddings; a match when the observed change is that stage's
        (its ``change_label``), a mismatch for another stage's instruction change or a query labelled no.
        Instruction changes of the same stage from two demonstrations are matches too."""
        m, s_count = inst.end.shape[:2]
        top = crop_rows(inst.end.shape[2], crop_top)
        grip = inst.end_grip.shape[-1]
        module = cls(seeded(seed, lambda: ChangeNet(dim, grip)), np.zeros((m, s_count, dim), np.float32), 0.5, top)
        net = module.net
        flat = lambda a: a.reshape(m * s_count, *a.shape[2:])  # noqa: E731
        i_start, i_end = module.crop(flat(inst.start)), module.crop(flat(inst.end))
        ig_start, ig_end = (torch.as_tensor(flat(g)) for g in (inst.start_grip, inst.end_grip))
        ins_stage = np.tile(np.arange(s_count), m)
        o_start, o_end = module.crop(q.frames[q.start]), module.crop(q.frames[q.end])
        og = torch.as_tensor(q.grip) if grip else torch.zeros((len(q.frames), 0))
        og_start, og_end = og[torch.as_tensor(q.start)], og[torch.as_tensor(q.end)]
        half = batch // 2

        def step(rng: np.random.Generator) -> torch.Tensor:
            qi = rng.integers(0, len(q), size=half)
            other = rng.random(half) < 0.25
            st = np.where(other, (q.stage[qi] + rng.integers(1, max(s_count, 2), size=half)) % s_count, q.stage[qi])
            same_q = q.change_label[qi] & (st == q.stage[qi])
            ii = rng.integers(0, m, size=half) * s_count + st
            a = rng.integers(0, m * s_count, size=batch - half)
            b_stage = np.where(rng.random(batch - half) < 0.5, ins_stage[a], rng.integers(0, s_count, size=batch - half))
            b = rng.integers(0, m, size=batch - half) * s_count + b_stage
            t = lambda arr, idx: arr[torch.as_tensor(idx)]  # noqa: E731
            c_obs = net.embed(shift(torch.cat([t(o_start, qi), t(i_start, a)]), rng), shift(torch.cat([t(o_end, qi), t(i_end, a)]), rng),
                              torch.cat([t(og_start, qi), t(ig_start, a)]), torch.cat([t(og_end, qi), t(ig_end, a)]))  # fmt: skip
            c_ins = net.embed(shift(torch.cat([t(i_start, ii), t(i_start, b)]), rng), shift(torch.cat([t(i_end, ii), t(i_end, b)]), rng),
                              torch.cat([t(ig_start, ii), t(ig_start, b)]), torch.cat([t(ig_end, ii), t(ig_end, b)]))  # fmt: skip
            same = torch.as_tensor(np.r_[same_q, ins_stage[a] == b_stage].astype(np.float32))
            bce = torch.nn.functional.binary_cross_entropy_with_logits(net.compare(c_ins, c_obs), same)
            return bce + contrastive(c_ins, c_obs, same, margin)

        losses = train(net, step, steps, lr, seed, max_seconds)
        with torch.inference_mode():
            module.prototypes = net.embed(i_start, i_end, ig_start, ig_end).numpy().reshape(m, s_count, dim).astype(np.float32)
        cg = calib.grip if grip else None
        p = module.probability(calib.frames[calib.start], calib.frames[calib.end], calib.stage,
                               None if cg is None else cg[calib.start], None if cg is None else cg[calib.end])  # fmt: skip
        module.threshold = calibrate(p, calib.change_label, higher_is_match=True)
        if per_stage:
            module.stage_threshold = calibrate_per_stage(p, calib.change_label, calib.stage, s_count, module.threshold)
        return module, losses

    def probability(self, start: np.ndarray, end: np.ndarray, stage: np.ndarray, start_grip: np.ndarray | None = None,
                    end_grip: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """Mean comparator probability, over the stage's instruction changes, that the observed change is the same."""
        stage = np.asarray(stage, np.int64)
        if len(stage) == 0:
            return np.zeros(0)
        gs, ge = self._grip(start_grip, len(stage)), self._grip(end_grip, len(stage))
        with torch.inference_mode():
            c = self.net.embed(self.crop(start), self.crop(end), gs, ge)  # (N, dim)
            protos = torch.as_tensor(self.prototypes[:, stage])  # (M, N, dim)
            m = protos.shape[0]
            logits = self.net.compare(protos.reshape(-1, protos.shape[-1]), c.repeat(m, 1)).reshape(m, -1)
            return torch.sigmoid(logits).mean(0).numpy().astype(np.float64)

    def judge(self, start: np.ndarray, end: np.ndarray, stage: np.ndarray, start_grip: np.ndarray | None = None,
              end_grip: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        threshold = self.threshold if self.stage_threshold is None else self.stage_threshold[np.asarray(stage)]
        return self.probability(start, end, stage, start_grip, end_grip) > threshold
