"""Compiled checks that run on every env step: divergence of the physics and contact queries.

Why compiled (numba): each was a few numpy calls on small arrays, 1-3 us apiece, against a microsecond
for the same loop in machine code; a control step runs several of them (see ``benchmarks/profile_step.py``).
No fast-math: every result is the IEEE result of the plain loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_RF1, _RF2 = "Array(float64, 1, 'A', readonly=True)", "Array(float64, 2, 'A', readonly=True)"
_RI2 = "Array(int32, 2, 'A', readonly=True)"
_RB1 = "Array(boolean, 1, 'A', readonly=True)"


@njit(f"Tuple((int64, boolean))(Array(int32, 1, 'A', readonly=True), int64[:], {_RF1}, {_RF1}, {_RF2})", cache=True)
def divergence(warnings: np.ndarray, kinds: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, mocap_pos: np.ndarray):
    """The number of MuJoCo warnings of ``kinds`` so far (``warnings`` is ``data.warning.number``) and whether
    positions, velocities and mocap positions are all finite."""
    count = 0
    for k in kinds:
        count += warnings[k]
    finite = True
    for v in qpos:
        finite &= math.isfinite(v)
    for v in qvel:
        finite &= math.isfinite(v)
    for row in mocap_pos:
        for v in row:
            finite &= math.isfinite(v)
    return count, finite


@njit(f"boolean({_RI2}, {_RB1}, {_RB1})", cache=True)
def touching(geom: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether any contact (``geom``: ``data.contact.geom``, one row per contact) joins a geom of mask ``a``
    with a geom of mask ``b`` (masks over all geoms)."""
    for c in range(geom.shape[0]):
        g1, g2 = geom[c, 0], geom[c, 1]
        if (a[g1] and b[g2]) or (a[g2] and b[g1]):
            return True
    return False


@njit(f"boolean({_RI2}, {_RF2}, {_RB1}, {_RB1}, {_RB1}, float64, float64, float64, float64)", cache=True)
def pinch(geom, frame, obj, left, right, ax, ay, az, min_cos) -> bool:
    """A two-sided pinch: a contact of the object (mask ``obj``) with each pad (masks ``left``, ``right``)
    whose normal (the first row of ``frame``) lies along the closing axis ``(ax, ay, az)``:
    ``|normal . axis| > min_cos``."""
    hit_left = hit_right = False
    for c in range(geom.shape[0]):
        g1, g2 = geom[c, 0], geom[c, 1]
        if not (obj[g1] or obj[g2]):
            continue
        if abs(frame[c, 0] * ax + frame[c, 1] * ay + frame[c, 2] * az) <= min_cos:
            continue
        hit_left |= left[g1] or left[g2]
        hit_right |= right[g1] or right[g2]
    return hit_left and hit_right


@njit(
    [
        "Tuple((float64[::1], boolean))(Array(float32, 1, 'A', readonly=True), float32[::1], float32[::1])",
        "Tuple((float64[::1], boolean))(Array(float64, 1, 'A', readonly=True), float32[::1], float32[::1])",
    ],
    cache=True,
)
def clip_action(action, low, high):
    """``action`` as float64 clipped into ``[low, high]``, and whether every entry is finite (when not, the
    clipped copy is meaningless: the caller reports the bad entries)."""
    out = np.empty(action.shape[0])
    finite = True
    for k in range(action.shape[0]):
        v = np.float64(action[k])
        finite &= math.isfinite(v)
        out[k] = min(max(v, np.float64(low[k])), np.float64(high[k]))
    return out, finite


@njit("boolean(Array(float32, 1, 'A', readonly=True))", cache=True)
def all_finite(x) -> bool:
    """Whether every entry of a float32 vector is finite."""
    for v in x:
        if not math.isfinite(v):
            return False
    return True


@njit(
    [
        "int64(Array(float32, 2, 'A', readonly=True), float32[::1], float32[::1], Array(boolean, 1, 'A', readonly=True), float64[:, ::1])",
        "int64(Array(float64, 2, 'A', readonly=True), float32[::1], float32[::1], Array(boolean, 1, 'A', readonly=True), float64[:, ::1])",
    ],
    cache=True,
)
def clip_actions(actions, low, high, rows, out):
    """:func:`clip_action` for a batch: row ``i`` of ``actions`` as float64 clipped into ``[low, high]`` in
    ``out[i]``; returns -1, or the first row of ``rows`` (the envs that act on this step) with an entry that
    is not finite (its clipped row is then meaningless: the caller reports the bad rows)."""
    bad = -1
    for i in range(actions.shape[0]):
        for k in range(actions.shape[1]):
            v = np.float64(actions[i, k])
            if bad < 0 and rows[i] and not math.isfinite(v):
                bad = i
            out[i, k] = min(max(v, np.float64(low[k])), np.float64(high[k]))
    return bad
