"""Depth features: depth values at a fixed grid of image locations (the paper's "Depth" features).

The paper estimated depth with MonoDepth and kept "an array of depth values in fixed image
locations"; our envs render metric depth directly (``depth=True``), so the feature is a ``rows x cols``
grid of samples at the centres of equal cells, optionally averaged over each cell (``pool``), which
trades a little spatial precision for robustness to single-pixel edges. It costs microseconds, which
makes it the cheapest feature per env step.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from stagegym.wrappers.features import Feature, Obs


class DepthFeature(Feature):
    """Depth (metres) sampled on a ``grid`` = (rows, cols) of fixed image locations.

    Args:
        grid: sample locations per axis (rows, cols); at the centre of each of the equal cells.
        pool: ``"point"`` (the paper: the value at each location) or ``"mean"`` (the cell's mean).
        max_depth: values are clipped here (the env's far plane is 3 m).
    """

    name: ClassVar[str] = "depth"
    inputs: ClassVar[tuple[str, ...]] = ("depth",)

    def __init__(self, grid: tuple[int, int] | list[int] = (12, 12), pool: str = "point", max_depth: float = 3.0) -> None:
        if pool not in ("point", "mean"):
            raise ValueError(f"pool must be 'point' or 'mean', got {pool!r}")
        self.grid = (int(grid[0]), int(grid[1]))
        if min(self.grid) < 1:
            raise ValueError(f"grid must be positive, got {grid}")
        self.pool = pool
        self.max_depth = float(max_depth)

    def config(self) -> dict[str, Any]:
        return {"grid": list(self.grid), "pool": self.pool, "max_depth": self.max_depth}

    @property
    def dim(self) -> int:
        return self.grid[0] * self.grid[1]

    def locations(self, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixel rows and columns of the sample grid (cell centres) for an image of this size."""
        gr, gc = self.grid
        if gr > height or gc > width:
            raise ValueError(f"a {gr}x{gc} depth grid does not fit a {height}x{width} image; use a smaller grid.")
        rows = ((np.arange(gr) + 0.5) * height / gr).astype(np.intp)
        cols = ((np.arange(gc) + 0.5) * width / gc).astype(np.intp)
        return rows, cols

    def transform(self, obs: Obs) -> np.ndarray:
        self.check_obs(obs)
        d = np.asarray(obs["depth"], dtype=np.float32)
        if d.ndim == 4:
            d = d[..., 0]
        if d.ndim != 3:
            raise ValueError(f"depth must have shape (N, H, W) or (N, H, W, 1), got {np.shape(obs['depth'])}")
        n, h, w = d.shape
        if self.pool == "point":
            rows, cols = self.locations(h, w)
            out = d[:, rows[:, None], cols[None, :]]
        else:
            gr, gc = self.grid
            r_edges = np.linspace(0, h, gr + 1).astype(np.intp)
            c_edges = np.linspace(0, w, gc + 1).astype(np.intp)
            # mean of each cell from a summed-area table: exact for uneven cells too
            sat = np.zeros((n, h + 1, w + 1), dtype=np.float64)
            sat[:, 1:, 1:] = d.cumsum(1).cumsum(2)
            r0, r1 = r_edges[:-1, None], r_edges[1:, None]
            c0, c1 = c_edges[None, :-1], c_edges[None, 1:]
            total = sat[:, r1, c1] - sat[:, r0, c1] - sat[:, r1, c0] + sat[:, r0, c0]
            out = total / ((r1 - r0) * (c1 - c0))
        return np.minimum(out.reshape(n, -1), self.max_depth).astype(np.float32)
