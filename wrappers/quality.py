"""Reward quality on held-out demonstrations: does a learned reward say what the simulator knows?

Every number here is computed on episodes the model was not fitted on (:func:`check_heldout` refuses
a dataset that shares seeds with the training data), for any :class:`~stagegym.contracts.RewardModel`:

* **stage accuracy** and its confusion matrix: the model's stage estimate, episode state threaded
  through :meth:`~stagegym.contracts.RewardModel.score` exactly as the live wrapper does, against the
  ground-truth stage being worked on, per frame (and per true stage);
* **VOC** (value-order correlation): Spearman's rho of the predicted potential with time, on expert
  episodes (which make progress at every step), averaged over episodes;
* **failure discrimination**: AUROC of the episode return, expert episodes against each failing kind
  (every mistake mode, random actions), and whether every expert episode out-earns every failing one;
* **policy ranking**: Kendall's tau between the learned-reward return and the true progress (stages
  done at the end, as a fraction) over a ladder of policies (expert, noisier experts, each mistake,
  random, whatever the episodes hold);
* **EPIC distance** (Gleave et al., 2021) to the simulator's progress: the Pearson distance of the two
  rewards after canonicalisation, which removes potential shaping. Potential-shaped rewards (the
  simulator's dense reward, our ``potential`` form) are therefore EPIC-equivalent to zero, so the
  distance is taken between what they shape *with*: the model's potential and the simulator's, each
  as a state reward ``R(s, s') = Phi(s')``. :func:`epic_distance` is the general sample-based form.

The metric functions take plain arrays, so the bench, the CLI and the tests share them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stagegym.contracts import RewardModel, RewardOutput
from stagegym.data.dataset import seed_ranges
from stagegym.wrappers.quality_plots import kind_examples


# ---------------------------------------------------------------------- metric functions
def voc(progress: np.ndarray) -> float:
    """Value-order correlation of one episode: Spearman's rho of ``progress`` with time (NaN when
    the progress is constant, which orders nothing)."""
    from scipy.stats import spearmanr

    p = np.asarray(progress, dtype=np.float64).ravel()
    if p.size < 2 or np.ptp(p) == 0:
        return float("nan")
    return float(spearmanr(p, np.arange(p.size)).statistic)


def auroc(positive: Sequence[float], negative: Sequence[float]) -> float:
    """Area under the ROC curve of scores that should rank ``positive`` above ``negative``: the
    probability a random positive out-scores a random negative, ties counting half. NaN if a side is empty."""
    pos, neg = np.asarray(positive, dtype=np.float64).ravel(), np.asarray(negative, dtype=np.float64).ravel()
    if pos.size == 0 or neg.size == 0:
        return float("nan")
    from sklearn.metrics import roc_auc_score

    return float(roc_auc_score(np.r_[np.ones(pos.size), np.zeros(neg.size)], np.r_[pos, neg]))


def kendall_tau(a: Sequence[float], b: Sequence[float]) -> float:
    """Kendall's tau-b of two rankings (ties handled); NaN with fewer than two items or a constant side."""
    from scipy.stats import kendalltau

    x, y = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"kendall_tau: inputs differ in length ({x.size} vs {y.size}).")
    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(kendalltau(x, y).statistic)


PairReward = Callable[[np.ndarray, np.ndarray], np.ndarray]


def epic_distance(
    reward_a: PairReward,
    reward_b: PairReward,
    s: np.ndarray,
    s_next: np.ndarray,
    pool: np.ndarray,
    *,
    gamma: float = 1.0,
) -> float:
    """EPIC pseudometric between two rewards over transitions ``(s[i], s_next[i])``.

    A reward is a function of two index arrays into a common set of states (``R(i, j)`` for the
    transition from state ``i`` to state ``j``), so learned models can score each state once. Each
    reward is canonicalised with independent next states drawn from ``pool`` (indices):
    ``C(R)(s, s') = R(s, s') + gamma E[R(s', S')] - E[R(s, S')] - gamma E[R(S, S')]``, which cancels
    any potential shaping ``gamma Phi(s') - Phi(s)``; the distance is ``sqrt((1 - rho) / 2)`` of their
    Pearson correlation rho over the transitions (0: equivalent up to shaping and scale, 1: opposed).
    NaN where a canonical reward is constant (e.g. a pure shaping term).
    """
    s, s_next, pool = (np.asarray(x, dtype=np.int64).ravel() for x in (s, s_next, pool))
    if s.shape != s_next.shape or s.size < 2 or pool.size == 0:
        raise ValueError("epic_distance needs >= 2 transitions (s, s_next of one length) and a non-empty pool")

    def canonical(reward: PairReward) -> np.ndarray:
        def mean_from(states: np.ndarray) -> np.ndarray:  # E_{S'}[R(x, S')] for every x in states
            rows = np.repeat(states, pool.size)
            cols = np.tile(pool, states.size)
            return np.asarray(reward(rows, cols), dtype=np.float64).reshape(states.size, pool.size).mean(1)

        base = np.asarray(reward(s, s_next), dtype=np.float64)
        return base + gamma * mean_from(s_next) - mean_from(s) - gamma * mean_from(pool).mean()

    ca, cb = canonical(reward_a), canonical(reward_b)
    if np.ptp(ca) < 1e-12 or np.ptp(cb) < 1e-12:
        return float("nan")
    rho = float(np.clip(np.corrcoef(ca, cb)[0, 1], -1.0, 1.0))
    return float(np.sqrt((1.0 - rho) / 2.0))


def state_reward_epic(phi_a: np.ndarray, phi_b: np.ndarray) -> float:
    """EPIC distance of two state rewards ``R(s, s') = Phi(s')`` over the same states: canonicalisation
    leaves ``Phi(s') - E[Phi]``, so it is the Pearson distance of the two potentials."""
    a, b = np.asarray(phi_a, dtype=np.float64).ravel(), np.asarray(phi_b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"state_reward_epic: inputs differ in length ({a.size} vs {b.size}).")
    if a.size < 2 or np.ptp(a) < 1e-12 or np.ptp(b) < 1e-12:
        return float("nan")
    rho = float(np.clip(np.corrcoef(a, b)[0, 1], -1.0, 1.0))
    return float(np.sqrt((1.0 - rho) / 2.0))


# ---------------------------------------------------------------------- held-out data
class SeedOverlapError(ValueError):
    """A held-out dataset that shares episode seeds with the data a model was fitted on."""


def _in_ranges(seed: int, ranges: Sequence[Sequence[int]]) -> bool:
    return any(lo <= seed <= hi for lo, hi in ranges)


def check_heldout(train_seeds: Sequence[Sequence[int]] | None, dataset: Any, *, what: str = "the model") -> None:
    """Refuse ``dataset`` if any of its episodes was reset with a seed in ``train_seeds`` (ranges)."""
    if not train_seeds:
        return
    shared = sorted({ep.seed for ep in dataset.episodes if _in_ranges(ep.seed, train_seeds)})
    if shared:
        shown = ", ".join(map(str, shared[:8])) + (" ..." if len(shared) > 8 else "")
        train = ", ".join(f"{lo}-{hi}" for lo, hi in train_seeds)
        raise SeedOverlapError(
            f"{len(shared)} episode(s) of the evaluation data use seeds {what} was fitted on ({shown}; training seeds {train}): "
            "that is not held-out data. Collect held-out demonstrations from other seeds, e.g. "
            "`stagegym demos collect ENV --seed 100000 --disjoint-from TRAIN.h5 --out heldout.h5`."
        )


# ---------------------------------------------------------------------- scoring episodes
def score_episodes(model: RewardModel, episodes: Sequence[Any], *, batch: int = 64) -> list[RewardOutput]:
    """Score every frame of each episode through ``model.score`` from ``init_state``, as the live wrapper
    does (the reset frame included), many episodes side by side in one batch per time step.

    An episode that has ended keeps being fed its last frame until the longest one ends; those outputs
    are dropped, and rows are independent, so the result equals scoring each episode alone.
    """
    keys = tuple(model.obs_keys)
    results: list[RewardOutput] = []
    for start in range(0, len(episodes), batch):
        group = list(episodes[start : start + batch])
        for ep in group:
            missing = [k for k in keys if getattr(ep, k, None) is None]
            if missing:
                raise ValueError(f"episode {ep.id} lacks {missing}, which the {model.name or type(model).__name__} reward reads; record them.")
        lengths = np.array([ep.num_frames for ep in group])
        state = model.init_state(len(group))
        rewards, stages, potentials = (np.zeros((len(group), lengths.max())) for _ in range(3))
        has_stage = has_potential = True
        for t in range(lengths.max()):
            idx = np.minimum(t, lengths - 1)
            obs = {k: np.stack([getattr(ep, k)[i] for ep, i in zip(group, idx)]) for k in keys}
            out, state = model.score(obs, state)
            rewards[:, t] = out.reward
            has_stage &= out.stage is not None
            has_potential &= out.potential is not None
            if out.stage is not None:
                stages[:, t] = out.stage
            if out.potential is not None:
                potentials[:, t] = out.potential
        for row, n in enumerate(lengths):
            results.append(
                RewardOutput(
                    reward=rewards[row, :n].copy(),
                    stage=stages[row, :n].astype(np.int64) if has_stage else None,
                    potential=potentials[row, :n].copy() if has_potential else None,
                )
            )
    return results


# ---------------------------------------------------------------------- the report
def policy_label(ep: Any) -> str:
    """The ladder rung of an episode: its kind, with the action noise for experts (``expert@0.3``)."""
    if ep.kind == "expert":
        return f"expert@{float(getattr(ep, 'noise', 0.0)):g}"
    return ep.kind


@dataclass
class QualityReport:
    """The held-out quality of one reward model on one dataset (see the module docstring)."""

    env_id: str
    stage_names: list[str]
    frames: int
    episodes: int
    stage_accuracy: float
    stage_accuracy_per_stage: list[float]
    confusion: np.ndarray
    voc: float
    voc_per_episode: list[float]
    returns: dict[str, list[float]]
    auroc: dict[str, float]
    expert_above_all: bool | None
    ladder: list[dict[str, Any]]
    kendall: float
    epic: float
    notes: list[str] = field(default_factory=list)
    #: Kendall tau of the rungs' mean final predicted potential (what the reward believes an episode
    #: reached) against their true progress: the ranking of the estimate itself, without the potential
    #: form's per-step cost ``(1 - gamma) * Phi`` that the summed return carries (an episode that stops in a
    #: late stage pays it every step until its time limit, so its return can fall below an idle one's)
    kendall_potential: float = float("nan")
    #: the predicted potential of every episode by ladder rung (for plots; not in :meth:`summary`)
    traces: dict[str, list[np.ndarray]] = field(default_factory=dict, repr=False)
    #: the first held-out episode of each kind with the model's reward and stage estimate on it
    #: (:func:`stagegym.wrappers.quality_plots.plot_episode_grid`; not in :meth:`summary`)
    examples: list[Any] = field(default_factory=list, repr=False)

    @property
    def auroc_min(self) -> float:
        vals = [v for v in self.auroc.values() if not np.isnan(v)]
        return float(min(vals)) if vals else float("nan")

    def summary(self) -> dict[str, Any]:
        """Plain JSON-ready numbers (the bench stores these in its records)."""
        return {
            "env_id": self.env_id, "frames": self.frames, "episodes": self.episodes,
            "stage_accuracy": self.stage_accuracy,
            "stage_accuracy_per_stage": dict(zip(self.stage_names, self.stage_accuracy_per_stage)),
            "confusion": self.confusion.tolist(), "voc": self.voc, "auroc": self.auroc, "auroc_min": self.auroc_min,
            "expert_above_all": self.expert_above_all, "kendall": self.kendall, "kendall_potential": self.kendall_potential, "epic": self.epic,
            "returns": {k: [float(x) for x in v] for k, v in self.returns.items()}, "ladder": self.ladder, "notes": self.notes,
        }  # fmt: skip

    def markdown(self, title: str = "") -> str:
        """The report as markdown tables: headline numbers, per-stage accuracy, returns by kind, ladder."""

        def f(x: float, pct: bool = False) -> str:
            if x is None or (isinstance(x, float) and np.isnan(x)):
                return "n/a"
            return f"{100 * x:.1f}" if pct else f"{x:.3f}"

        lines = [f"### {title}" if title else "", ""]
        lines += ["| stage acc. [%] | VOC | AUROC (worst kind) | expert above all | Kendall tau | EPIC |", "|---|---|---|---|---|---|"]
        above = "n/a" if self.expert_above_all is None else ("yes" if self.expert_above_all else "no")
        lines.append(f"| {f(self.stage_accuracy, True)} | {f(self.voc)} | {f(self.auroc_min)} | {above} | {f(self.kendall)} | {f(self.epic)} |")
        lines += ["", "| true stage | frames | accuracy [%] |", "|---|---|---|"]
        for k, name in enumerate(self.stage_names):
            lines.append(f"| {k}. {name} | {int(self.confusion[k].sum())} | {f(self.stage_accuracy_per_stage[k], True)} |")
        lines += ["", "| episodes | n | return (mean, min..max) | AUROC expert vs it |", "|---|---|---|---|"]
        for kind, vals in self.returns.items():
            v = np.asarray(vals)
            auc = "-" if kind == "expert" else f(self.auroc.get(kind, float("nan")))
            lines.append(f"| {kind} | {v.size} | {v.mean():.3f} ({v.min():.3f}..{v.max():.3f}) | {auc} |")
        lines += ["", f"Kendall tau of the final predicted potential against true progress: {f(self.kendall_potential)}", ""]
        lines += ["| policy | episodes | learned return | final predicted potential | true progress |", "|---|---|---|---|---|"]
        for rung in self.ladder:
            phi = rung.get("learned_final_potential")
            phi_s = "n/a" if phi is None else f"{phi:.3f}"
            lines.append(f"| {rung['policy']} | {rung['episodes']} | {rung['learned_return']:.3f} | {phi_s} | {rung['true_progress']:.3f} |")
        lines += [f"- {n}" for n in self.notes]
        return "\n".join(lines).strip() + "\n"


def evaluate(model: RewardModel, dataset: Any, *, extra: Sequence[Any] = (), train_seeds: Sequence[Sequence[int]] | None = None) -> QualityReport:
    """The held-out quality of ``model`` on ``dataset`` (a :class:`~stagegym.data.Dataset`).

    ``extra`` are more episodes for the policy ladder (e.g. experts with more action noise, recorded
    with :func:`stagegym.data.record_rollouts`); ``train_seeds`` (ranges) refuses an overlap.
    """
    episodes = list(dataset.episodes) + list(extra)
    if not episodes:
        raise ValueError("no episodes to evaluate on")
    check_heldout(train_seeds, dataset)
    if extra:
        check_heldout(train_seeds, _Episodes(extra), what="the model")
    num_stages = int(dataset.meta.num_stages)
    names = list(dataset.meta.stage_names)
    outs = score_episodes(model, episodes)
    notes: list[str] = []

    # stage accuracy, frame-weighted, on the dataset's own episodes
    conf = np.zeros((num_stages, num_stages), dtype=np.int64)
    if all(o.stage is not None for o in outs):
        for ep, out in zip(episodes, outs):
            truth = np.minimum(ep.stage, num_stages - 1)
            pred = np.clip(out.stage, 0, num_stages - 1)
            np.add.at(conf, (truth, pred), 1)
        total = conf.sum()
        acc = float(np.trace(conf) / total) if total else float("nan")
        per = [float(conf[k, k] / conf[k].sum()) if conf[k].sum() else float("nan") for k in range(num_stages)]
    else:
        acc, per = float("nan"), [float("nan")] * num_stages
        notes.append("the model gives no stage estimate: stage accuracy n/a")

    # VOC on successful expert episodes
    vocs = [voc(o.potential) for ep, o in zip(episodes, outs) if ep.kind == "expert" and ep.success and o.potential is not None]
    voc_mean = float(np.nanmean(vocs)) if vocs and not np.all(np.isnan(vocs)) else float("nan")
    if not vocs:
        notes.append("no potential or no successful expert episode: VOC n/a")

    # returns by kind (the reset frame's reward is not part of an episode's return)
    returns: dict[str, list[float]] = {}
    for ep, o in zip(dataset.episodes, outs):
        returns.setdefault(ep.kind, []).append(float(o.reward[1:].sum()))
    expert = returns.get("expert", [])
    failing = {k: v for k, v in returns.items() if k != "expert"}
    aucs = {k: auroc(expert, v) for k, v in failing.items()}
    above = None
    if expert and failing:
        above = bool(min(expert) > max(max(v) for v in failing.values()))

    # the policy ladder: learned return vs true progress, per policy
    groups: dict[str, list[tuple[float, float, float]]] = {}
    for ep, o in zip(episodes, outs):
        true_progress = float(min(int(ep.stage[-1]), num_stages) / num_stages)
        final_phi = float(o.potential[-1]) if o.potential is not None and len(o.potential) else float("nan")
        groups.setdefault(policy_label(ep), []).append((float(o.reward[1:].sum()), final_phi, true_progress))
    ladder = [
        {"policy": p, "episodes": len(v), "learned_return": float(np.mean([a for a, _, _ in v])),
         "learned_final_potential": float(np.mean([b for _, b, _ in v])), "true_progress": float(np.mean([c for _, _, c in v]))}
        for p, v in groups.items()
    ]  # fmt: skip
    ladder.sort(key=lambda r: -r["true_progress"])
    tau = kendall_tau([r["learned_return"] for r in ladder], [r["true_progress"] for r in ladder])
    phis = [r["learned_final_potential"] for r in ladder]
    tau_phi = float("nan") if any(np.isnan(phis)) else kendall_tau(phis, [r["true_progress"] for r in ladder])

    # EPIC between the model's potential and the simulator's (where both are known)
    epic = float("nan")
    env_phi = [getattr(ep, "potential", None) for ep in episodes]
    if all(p is not None for p in env_phi) and all(o.potential is not None for o in outs):
        epic = state_reward_epic(np.concatenate([o.potential for o in outs]), np.concatenate(env_phi))
    else:
        notes.append("EPIC n/a: the episodes carry no simulator potential (datasets recorded before it was stored) or the model reports none")

    traces: dict[str, list[np.ndarray]] = {}
    for ep, o in zip(episodes, outs):
        if o.potential is not None:
            traces.setdefault(policy_label(ep), []).append(o.potential)

    return QualityReport(
        env_id=dataset.meta.env_id, stage_names=names, frames=int(sum(ep.num_frames for ep in episodes)), episodes=len(episodes),
        stage_accuracy=acc, stage_accuracy_per_stage=per, confusion=conf, voc=voc_mean, voc_per_episode=[float(v) for v in vocs],
        returns=returns, auroc=aucs, expert_above_all=above, ladder=ladder, kendall=tau, kendall_potential=tau_phi, epic=epic, notes=notes, traces=traces,
        examples=kind_examples(dataset.episodes, outs[: len(dataset.episodes)]),
    )  # fmt: skip


def plot_potentials(report: QualityReport, path: Any, *, title: str = "") -> None:
    """PNG of the predicted potential against time, one line per episode, a colour per ladder rung:
    a good progress estimate rises on experts and stays low on failures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    colours = plt.get_cmap("tab10")
    for i, (rung, arrays) in enumerate(report.traces.items()):
        for j, phi in enumerate(arrays):
            ax.plot(np.arange(len(phi)), phi, color=colours(i % 10), alpha=0.6, lw=1, label=rung if j == 0 else None)
    ax.set_xlabel("step (control steps)")
    ax.set_ylabel("predicted potential (0 = start, 1 = all stages done)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title or f"{report.env_id}: predicted potential on held-out episodes", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


@dataclass
class _Episodes:
    episodes: list[Any]


#: action noise of the ladder's extra expert rungs (the held-out data's own experts are the first rung)
LADDER_NOISE = (0.3, 1.0, 3.0)


def noisy_expert_episodes(dataset: Any, noises: Sequence[float] = LADDER_NOISE, episodes: int = 3, *, seed: int | None = None,
                          avoid: Sequence[Sequence[int]] | None = None) -> list[Any]:  # fmt: skip
    """Episodes of the expert with growing action noise, recorded from the env of ``dataset`` (same
    kwargs, so same camera and image), for the policy ladder. Failed episodes are kept: they are rungs.

    Seeds start after every seed of ``dataset`` and of ``avoid`` (the training ranges), unless given.
    """
    import gymnasium as gym

    from stagegym.data import record_rollouts

    if seed is None:
        known = [ep.seed for ep in dataset.episodes] + [hi for _, hi in (avoid or ())]
        seed = max(known, default=-1) + 1
    kwargs = dict(dataset.meta.env_kwargs)
    out: list[Any] = []
    for i, noise in enumerate(noises):
        rec = record_rollouts(
            lambda: gym.make(dataset.meta.env_id, **kwargs), int(episodes), noise=float(noise), seed=seed + i * 1000,
            depth=bool(kwargs.get("depth")), successful_only=False,
        )  # fmt: skip
        out.extend(rec.episodes)
    return out


__all__ = [
    "LADDER_NOISE", "QualityReport", "SeedOverlapError", "noisy_expert_episodes", "plot_potentials", "auroc", "check_heldout", "epic_distance", "evaluate", "kendall_tau",
    "policy_label", "score_episodes", "seed_ranges", "state_reward_epic", "voc",
]  # fmt: skip
