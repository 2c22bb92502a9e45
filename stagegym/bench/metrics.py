"""Statistics of the benchmark: IQM with stratified-bootstrap confidence intervals for aggregates
across seeds and tasks (reward quality is :mod:`stagegym.wrappers.quality`'s).

Why these: a few seeds of RL give skewed, outlier-prone scores, and the mean hides that while the
median throws most of the data away; the interquartile mean (IQM, the 25%-trimmed mean over all
runs of all tasks) is the robust middle ground recommended by Agarwal et al., "Deep RL at the Edge
of the Statistical Precipice" (NeurIPS 2021). Its uncertainty comes from a *stratified* bootstrap:
runs are resampled with replacement *within each task*, so every resample keeps the task mix and the
interval reflects seed noise, not which tasks happened to be drawn.

The aggregates use ``rliable`` (the paper's library) when it is installed, and an equivalent
vectorised numpy implementation otherwise (also used for ragged score sets, where seeds differ by
task, which rliable's matrix interface cannot take). The tests check both against hand computations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Scores = np.ndarray | Sequence[np.ndarray]


# ---------------------------------------------------------------------- IQM
def iqm(scores: Scores) -> float:
    """Interquartile mean over every score of every task: drop the lowest and highest
    ``floor(0.25 n)`` values, average the rest (``scipy.stats.trim_mean(x, 0.25)``)."""
    flat = _flatten(scores)
    return float(_iqm_rows(flat[None, :])[0])


def _iqm_rows(x: np.ndarray) -> np.ndarray:
    """IQM of each row of a 2-D array (vectorised over bootstrap resamples)."""
    n = x.shape[1]
    cut = int(0.25 * n)
    s = np.sort(x, axis=1)
    return s[:, cut : n - cut].mean(axis=1)


def _flatten(scores: Scores) -> np.ndarray:
    if isinstance(scores, np.ndarray):
        return scores.astype(float).ravel()
    return np.concatenate([np.asarray(s, dtype=float).ravel() for s in scores])


def _as_tasks(scores: Scores) -> list[np.ndarray]:
    """Per-task run arrays from a ``(runs x tasks)`` matrix or a list of 1-D arrays."""
    if isinstance(scores, np.ndarray):
        m = scores.astype(float)
        if m.ndim == 1:
            m = m[:, None]
        return [m[:, j] for j in range(m.shape[1])]
    return [np.asarray(s, dtype=float).ravel() for s in scores]


@dataclass(frozen=True)
class Interval:
    """A point estimate with its confidence interval; ``method`` says which implementation made it."""

    point: float
    low: float
    high: float
    method: str

    def fmt(self, pct: bool = True) -> str:
        if pct:
            return f"{100 * self.point:.1f}% [{100 * self.low:.1f}, {100 * self.high:.1f}]"
        return f"{self.point:.3g} [{self.low:.3g}, {self.high:.3g}]"


def stratified_bootstrap(
    scores: Scores,
    statistic: str = "iqm",
    *,
    reps: int = 2000,
    ci: float = 0.95,
    seed: int = 0,
) -> Interval:
    """Percentile CI of ``statistic`` ('iqm' or 'mean') under a stratified bootstrap, in numpy.

    Each of ``reps`` resamples draws, for every task separately, as many runs as it has, with
    replacement; the statistic pools the resampled runs of all tasks.
    """
    tasks = _as_tasks(scores)
    if not tasks or any(t.size == 0 for t in tasks):
        raise ValueError("stratified_bootstrap: every task needs at least one run.")
    rng = np.random.default_rng(seed)
    stat = _row_statistic(statistic)
    samples = np.concatenate([t[rng.integers(0, t.size, size=(reps, t.size))] for t in tasks], axis=1)
    boot = stat(samples)
    point = float(stat(np.concatenate(tasks)[None, :])[0])
    alpha = (1.0 - ci) / 2.0
    low, high = np.percentile(boot, [100 * alpha, 100 * (1 - alpha)])
    return Interval(point, float(low), float(high), "numpy")


def _row_statistic(statistic: str) -> Callable[[np.ndarray], np.ndarray]:
    if statistic == "iqm":
        return _iqm_rows
    if statistic == "mean":
        return lambda x: x.mean(axis=1)
    raise ValueError(f"statistic must be 'iqm' or 'mean', got {statistic!r}.")


def rliable_available() -> bool:
    try:
        import rliable.library  # noqa: F401
        import rliable.metrics  # noqa: F401
    except Exception:  # noqa: BLE001 - any import problem means: use numpy
        return False
    return True


def interval_estimate(
    scores: Scores,
    statistic: str = "iqm",
    *,
    reps: int = 2000,
    ci: float = 0.95,
    seed: int = 0,
    use_rliable: bool | None = None,
) -> Interval:
    """IQM (or mean) with a stratified-bootstrap CI: rliable for a ``(runs x tasks)`` matrix when it is
    installed (``use_rliable=None``: auto), the numpy implementation otherwise."""
    rectangular = isinstance(scores, np.ndarray) or len({np.asarray(s).size for s in scores}) == 1
    if use_rliable is None:
        use_rliable = rectangular and rliable_available()
    if not use_rliable:
        return stratified_bootstrap(scores, statistic, reps=reps, ci=ci, seed=seed)
    if not rectangular:
        raise ValueError("rliable needs the same number of runs for every task; use the numpy estimate.")
    matrix = np.stack(_as_tasks(scores), axis=1)  # (runs x tasks)
    return _rliable_estimate(matrix, statistic, reps=reps, ci=ci, seed=seed)


def _rliable_estimate(matrix: np.ndarray, statistic: str, *, reps: int, ci: float, seed: int) -> Interval:
    from rliable import library as rly
    from rliable import metrics as rlm

    func = rlm.aggregate_iqm if statistic == "iqm" else rlm.aggregate_mean
    if statistic not in ("iqm", "mean"):
        raise ValueError(f"statistic must be 'iqm' or 'mean', got {statistic!r}.")
    # rliable's StratifiedBootstrap draws its indices from the *global* numpy RNG (its random_state
    # argument does not reach them), so seed that for repeatable reports and restore the caller's state.
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        points, intervals = rly.get_interval_estimates(
            {"m": matrix},
            lambda x: np.array([func(x)]),
            reps=reps,
            confidence_interval_size=ci,
        )
    finally:
        np.random.set_state(state)
    lo, hi = intervals["m"][:, 0]
    return Interval(float(points["m"][0]), float(lo), float(hi), "rliable")
