"""Takeover demonstrations for teleop-replay: the model drives, the operator takes over, the takeover is learned.

A model trained only on the operator's demonstrations has seen only the states the operator visits. Online,
its small errors lead it elsewhere (a grasp closed in the air, a corner let go short of the opposite one, a
hand wandering over the table), and nothing in the demonstrations says how to come back. A *takeover
demonstration* (the idea of DAgger, Ross et al. 2011, with the expert's own roll-out instead of per-step
labels, as in human-gated DAgger) starts the same way as a test trial: the model generates the motion alone
(``P = 0``) for ``switch`` steps; then the scripted operator takes over from wherever the model left the robot
and the cloth (:meth:`FoldOperator.resume`): it carries on a corner a hand holds, grasps a corner again if
none is held, or, if the cloth is already folded, releases and goes home. The model's own steps are inputs
only (their rows are masked as targets, :func:`row_weights`); what the TDNN learns from the episode is the
operator's way back from the model's mistakes.

:class:`TakeoverOperator` is a demonstrator for :func:`stagegym.data.collect.collect` (its ``driver``):
``collect(..., driver=takeover_driver(model, switch=(10, 120), noise=0.15))``; :func:`merge_takeovers` joins the
rounds to the demonstrations for :meth:`TeleopModel.fit`.

Measured on Cloth Fold (``benchmarks/nextage/teleop_takeover.py``, one round of 35 takeovers, three TDNN seeds,
the selection seeds): 28-30 of 36 trials grabbed and folded, against 26-33 for the same refits without the
takeovers, so no gain beyond the spread of the refits; a second round: 26 of 36 for both seeds tried. The
teleop-replay agent does not use it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from stagegym.envs.nextage.teleop import MANUAL
from stagegym.wrappers.teleop.model import TeleopModel
from stagegym.wrappers.teleop.replay import TeleopPolicy

#: the command level recorded for the model's own steps (it drives the hands directly, like the manual level)
MODEL_LEVEL = MANUAL


class TakeoverOperator:
    """The model alone for ``switch`` steps, then the scripted operator (:class:`FoldOperator`) from there on.

    ``mistake_span`` is ``(0, switch)`` once the operator has taken over (the model's steps, not to be
    imitated), or ``(0, steps)`` while the model still drives (an episode it ends on its own is all
    model). ``took_over`` says whether the operator did; ``folded_at_switch`` whether the cloth was
    already folded then (the operator only released and went home)."""

    def __init__(self, env: Any, model: TeleopModel, switch: int, *, noise: float = 0.0, seed: int | None = None) -> None:
        if switch < 0:
            raise ValueError(f"TakeoverOperator: switch is a step count >= 0; got {switch}.")
        self.env, self.model, self.switch, self.noise, self.seed = env, model, int(switch), float(noise), seed
        self.learner = TeleopPolicy(env, model)
        self.operator = None
        self.level = MODEL_LEVEL
        self.steps = 0
        self.took_over = False
        self.folded_at_switch = False

    def reset(self) -> None:
        """A demonstrator is made per episode (``driver(env)`` after each reset)."""

    @property
    def mistake_span(self) -> tuple[int, int]:
        return (0, self.switch if self.took_over else self.steps)

    def act(self, obs: Any) -> np.ndarray:
        from stagegym.envs.nextage.cloth_fold import FoldOperator

        self.steps += 1
        if self.steps <= self.switch:
            self.level = MODEL_LEVEL
            return self.learner(obs)
        if self.operator is None:  # from the state the model left: END if folded, the carry if a hand holds the cloth
            self.operator = FoldOperator(self.env, noise=self.noise, seed=self.seed).resume()
            self.took_over = True
            self.folded_at_switch = self.operator.phase == "end"
        action = self.operator.act(obs)
        self.level = self.operator.level
        return action


def takeover_driver(model: TeleopModel, switch: tuple[int, int], *, noise: float = 0.0, seed: int = 0,
                    made: list[TakeoverOperator] | None = None) -> Callable[[Any], TakeoverOperator]:  # fmt: skip
    """A ``driver`` for :func:`~stagegym.data.collect.collect`: each episode a :class:`TakeoverOperator` whose
    switch step is drawn uniformly from ``switch = (lo, hi)`` (inclusive) by a generator seeded with ``seed``;
    ``made`` (a list) collects every operator made, in order (failed episodes, which ``collect`` redoes,
    included: the last one made is the written episode's)."""
    lo, hi = int(switch[0]), int(switch[1])
    if not 0 <= lo <= hi:
        raise ValueError(f"takeover_driver: switch must be (lo, hi) with 0 <= lo <= hi; got {switch}.")
    rng = np.random.default_rng(seed)

    def driver(env: Any) -> TakeoverOperator:
        op = TakeoverOperator(env, model, int(rng.integers(lo, hi + 1)), noise=noise, seed=int(rng.integers(2**31)))
        if made is not None:
            made.append(op)
        return op

    return driver


def row_weights(num_frames: Sequence[int], spans: Sequence[tuple[int, int] | None]) -> np.ndarray:
    """One TDNN target weight per frame of episodes with ``num_frames`` frames each: 0 for the rows that follow
    an action of the episode's ``span`` (row ``r`` is the observation after action ``r - 1``), 1 elsewhere;
    ``None``: nothing masked. For :meth:`TeleopModel.fit`'s ``row_weights``."""
    if len(num_frames) != len(spans):
        raise ValueError(f"row_weights: one span per episode; got {len(spans)} spans for {len(num_frames)} episodes.")
    out = []
    for n, span in zip(num_frames, spans):
        w = np.ones(int(n), np.float32)
        if span is not None:
            w[span[0] + 1 : span[1] + 1] = 0.0
        out.append(w)
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def merge_takeovers(demos: Any, takeovers: Sequence[tuple[Any, Sequence[tuple[int, int] | None]]]) -> tuple[Any, np.ndarray]:
    """The operator's demonstrations (their successful expert episodes) and each round's takeover episodes
    (a dataset and one span per episode, :attr:`TakeoverOperator.mistake_span`) as one dataset, episodes
    renumbered in that order, and its TDNN row weights (:func:`row_weights`: the model's own steps masked)."""
    import dataclasses

    from stagegym.data import Dataset

    groups = [(demos.expert().episodes, [None] * len(demos.expert()))]
    for ds, spans in takeovers:
        eps = ds.episodes
        if len(spans) != len(eps) or any(ep.kind != "expert" or not ep.success for ep in eps):
            raise ValueError(f"merge_takeovers: one span per episode, and successful episodes only; got {len(spans)} spans for {ds.summary()}.")
        groups.append((eps, list(spans)))
    episodes = [dataclasses.replace(ep, id=i) for i, ep in enumerate(ep for eps, _ in groups for ep in eps)]
    spans_all = [sp for _, spans in groups for sp in spans]
    return Dataset.from_episodes(demos.meta, episodes), row_weights([ep.num_frames for ep in episodes], spans_all)


__all__ = ["MODEL_LEVEL", "TakeoverOperator", "merge_takeovers", "row_weights", "takeover_driver"]
