"""Histogram of Oriented Gradients with block normalisation (Dalal & Triggs; the paper's "HOG" features).

The image is split into cells; each cell holds a histogram of gradient orientations (unsigned,
0-180 degrees) weighted by gradient magnitude; overlapping blocks of cells are contrast-normalised
(the paper uses the L1 norm, ``v / (|v|_1 + eps)``) so the descriptor tolerates lighting changes.

The computation is scikit-image's ``skimage.feature.hog`` (same gradients, the colour channel with the
largest gradient per pixel, hard orientation binning, the same block norms; the tests check equality
to 1e-5), vectorised over a batch in numpy, in float32: skimage works one image at a time through
Python and costs ~1 ms per 64x64 frame, a third of a pixel env step; this costs ~0.12-0.25 ms.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from stagegym.wrappers.features import Feature, Obs

BLOCK_NORMS = ("L1", "L1-sqrt", "L2", "L2-Hys")


class HOGFeature(Feature):
    """HOG descriptor of each RGB (or grey) frame.

    Args:
        orientations: orientation bins over 0-180 degrees.
        pixels_per_cell: cell size (rows, cols).
        cells_per_block: block size in cells (rows, cols); blocks overlap by all but one cell.
        block_norm: ``L1`` (the paper), ``L1-sqrt``, ``L2`` or ``L2-Hys``.
        gray: compute on the luminance instead of the strongest colour channel.
    """

    name: ClassVar[str] = "hog"
    #: small batches stay in cache: 16 frames at a time is ~3x faster per frame than 256
    batch_size: int = 16

    def __init__(
        self,
        orientations: int = 9,
        pixels_per_cell: tuple[int, int] | list[int] = (8, 8),
        cells_per_block: tuple[int, int] | list[int] = (2, 2),
        block_norm: str = "L1",
        gray: bool = False,
        eps: float = 1e-5,
    ) -> None:
        if block_norm not in BLOCK_NORMS:
            raise ValueError(f"block_norm={block_norm!r} is not one of {BLOCK_NORMS}")
        if not 1 <= orientations <= 360:
            raise ValueError(f"orientations must be in 1-360, got {orientations}")
        self.orientations = int(orientations)
        self.pixels_per_cell = (int(pixels_per_cell[0]), int(pixels_per_cell[1]))
        self.cells_per_block = (int(cells_per_block[0]), int(cells_per_block[1]))
        if min(self.pixels_per_cell + self.cells_per_block) < 1:
            raise ValueError(f"pixels_per_cell and cells_per_block must be >= 1, got {pixels_per_cell}, {cells_per_block}")
        self.block_norm = block_norm
        self.gray = bool(gray)
        self.eps = float(eps)
        self._dim: int | None = None
        self._index_key: tuple[int, ...] | None = None
        self._index = np.zeros(0, dtype=np.intp)

    def config(self) -> dict[str, Any]:
        return {
            "orientations": self.orientations,
            "pixels_per_cell": list(self.pixels_per_cell),
            "cells_per_block": list(self.cells_per_block),
            "block_norm": self.block_norm,
            "gray": self.gray,
            "eps": self.eps,
        }

    def output_dim(self, height: int, width: int) -> int:
        ncr, ncc = height // self.pixels_per_cell[0], width // self.pixels_per_cell[1]
        nbr, nbc = ncr - self.cells_per_block[0] + 1, ncc - self.cells_per_block[1] + 1
        if nbr <= 0 or nbc <= 0:
            raise ValueError(
                f"a {height}x{width} image is too small for HOG with pixels_per_cell={self.pixels_per_cell} and "
                f"cells_per_block={self.cells_per_block}; use smaller cells or blocks."
            )
        return nbr * nbc * self.cells_per_block[0] * self.cells_per_block[1] * self.orientations

    @property
    def dim(self) -> int:
        if self._dim is None:
            raise RuntimeError("HOGFeature.dim is known after the first transform (it depends on the image size)")
        return self._dim

    def transform(self, obs: Obs) -> np.ndarray:
        self.check_obs(obs)
        img = np.asarray(obs["pixels"])
        if img.ndim == 3:
            img = img[None]
        if img.ndim != 4:
            raise ValueError(f"HOG expects pixels of shape (N, H, W, C), got {img.shape}")
        n, h, w, _ = img.shape
        self._dim = self.output_dim(h, w)
        # float32 is exact enough: gradients of uint8 images are small integers, whose angles never
        # come within float32 error of a bin edge other than 0 degrees (hit exactly either way)
        img = img.astype(np.float32)
        if self.gray and img.shape[-1] == 3:
            # skimage's rgb2gray: scaled to [0, 1], then its luminance weights
            img = (img / np.float32(255.0)) @ np.array([0.2125, 0.7154, 0.0721], dtype=np.float32)
            img = img[..., None]
        cr, cc = self.pixels_per_cell
        ncr, ncc = h // cr, w // cc
        g_row, g_col = _gradients(img, ncr * cr, ncc * cc)
        sq = g_row * g_row + g_col * g_col
        if img.shape[-1] > 1:
            # the channel with the largest gradient, first on ties (as np.argmax), without argmax's cost
            best, row, col = sq[..., 0], g_row[..., 0], g_col[..., 0]
            for ch in range(1, sq.shape[-1]):
                better = sq[..., ch] > best
                best = np.where(better, sq[..., ch], best)
                row = np.where(better, g_row[..., ch], row)
                col = np.where(better, g_col[..., ch], col)
            g_row, g_col = row, col
            magnitude = np.sqrt(best)
        else:
            g_row, g_col, magnitude = g_row[..., 0], g_col[..., 0], np.sqrt(sq[..., 0])
        # np.hypot is ~20x slower than sqrt here and agrees on these small integers
        orientation = np.arctan2(g_row, g_col) * np.float32(180.0 / np.pi)
        orientation += np.float32(180.0) * (orientation < 0)  # == % 180 on (-180, 180]
        orientation[orientation >= 180.0] -= np.float32(180.0)
        bins = self._bins(orientation)
        nb = self.orientations
        index = self._cell_index(n, ncr, cr, ncc, cc) + bins.reshape(n, -1)
        cells = np.bincount(index.ravel(), weights=magnitude.ravel(), minlength=n * ncr * ncc * nb)
        cells = (cells.reshape(n, ncr, ncc, nb) / (cr * cc)).astype(np.float32)
        br, bc = self.cells_per_block
        nbr, nbc = ncr - br + 1, ncc - bc + 1
        blocks = np.empty((n, nbr, nbc, br, bc, nb), dtype=np.float32)
        for i in range(br):
            for j in range(bc):
                blocks[:, :, :, i, j, :] = cells[:, i : i + nbr, j : j + nbc, :]
        blocks = _normalize(blocks, self.block_norm, self.eps)
        return blocks.reshape(n, -1).astype(np.float32)

    def _bins(self, orientation: np.ndarray) -> np.ndarray:
        """Bin ``i`` holds ``180 i / n <= o < 180 (i + 1) / n``; the floor of ``o n / 180`` gets it right
        for uint8 images, whose gradient angles never land within rounding error of an edge but 0."""
        b = (orientation * np.float32(self.orientations / 180.0)).astype(np.intp)
        return np.minimum(b, self.orientations - 1, out=b)

    def _cell_index(self, n: int, ncr: int, cr: int, ncc: int, cc: int) -> np.ndarray:
        """Flat ``(image, cell row, cell col, 0)`` histogram index of every pixel, cached per shape."""
        key = (n, ncr, cr, ncc, cc)
        if self._index_key != key:
            rows = np.repeat(np.arange(ncr), cr)
            cols = np.repeat(np.arange(ncc), cc)
            cell = (rows[:, None] * ncc + cols[None, :]).ravel()
            img = np.arange(n)[:, None] * (ncr * ncc)
            self._index = ((img + cell[None, :]) * self.orientations).astype(np.intp)
            self._index_key = key
        return self._index


def _gradients(img: np.ndarray, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Central differences along rows and columns, zero on the border (skimage's ``_hog_channel_gradient``),
    for the top-left ``rows x cols`` pixels (those the cells cover)."""
    n, h, w, c = img.shape
    g_row = np.zeros((n, rows, cols, c), dtype=img.dtype)
    g_col = np.zeros((n, rows, cols, c), dtype=img.dtype)
    r1, c1 = min(rows, h - 1), min(cols, w - 1)
    np.subtract(img[:, 2 : r1 + 1, :cols], img[:, : r1 - 1, :cols], out=g_row[:, 1:r1])
    np.subtract(img[:, :rows, 2 : c1 + 1], img[:, :rows, : c1 - 1], out=g_col[:, :, 1:c1])
    return g_row, g_col


def _normalize(blocks: np.ndarray, method: str, eps: float) -> np.ndarray:
    axes = (3, 4, 5)
    if method == "L1":
        return blocks / (np.abs(blocks).sum(axis=axes, keepdims=True) + eps)
    if method == "L1-sqrt":
        return np.sqrt(blocks / (np.abs(blocks).sum(axis=axes, keepdims=True) + eps))
    if method == "L2":
        return blocks / np.sqrt((blocks**2).sum(axis=axes, keepdims=True) + eps**2)
    out = blocks / np.sqrt((blocks**2).sum(axis=axes, keepdims=True) + eps**2)  # L2-Hys
    out = np.minimum(out, 0.2)
    return out / np.sqrt((out**2).sum(axis=axes, keepdims=True) + eps**2)
