"""Batched HOG (histograms of oriented gradients) for a stack of images ``(N, H, W)``.

Hand-written because OpenCV 5 dropped ``HOGDescriptor`` and scikit-image is not a dependency; it
follows Dalal & Triggs / ``skimage.feature.hog``: centred [-1, 0, 1] gradients (0 on the image border),
unsigned orientation in [0, 180) degrees binned into ``orientations`` bins (bin centres at
(i + 0.5) * 180 / bins, magnitude split linearly between the two nearest bins, or all into the bin the
angle falls in when ``interpolate=False``), per-cell sums, overlapping blocks of ``block`` x ``block``
cells normalised with L2-Hys (L2, clip at 0.2, L2 again), flattened block-major to (N, D).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np


@dataclass(frozen=True)
class HogParams:
    cell: int = 8              # cell size, pixels (square)
    block: int = 2             # block size, cells (square), stride one cell
    orientations: int = 9      # unsigned orientation bins over 180 degrees
    interpolate: bool = True   # split magnitude linearly between the two nearest bins
    clip: float = 0.2          # L2-Hys clipping
    eps: float = 1e-5

    def n_cells(self, shape: tuple[int, int]) -> tuple[int, int]:
        return shape[0] // self.cell, shape[1] // self.cell

    def length(self, shape: tuple[int, int]) -> int:
        cy, cx = self.n_cells(shape)
        return max(cy - self.block + 1, 0) * max(cx - self.block + 1, 0) * self.block ** 2 * self.orientations


def gradients(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centred differences along rows (gy) and columns (gx) of (N, H, W), zero on each image's border."""
    stack = np.asarray(stack, np.float32)
    n, h, w = stack.shape
    flat = stack.reshape(n * h, w)
    k = np.array([[-1.0, 0.0, 1.0]], np.float32)
    gx = cv2.filter2D(flat, cv2.CV_32F, k, borderType=cv2.BORDER_CONSTANT).reshape(n, h, w)
    gy = cv2.filter2D(flat, cv2.CV_32F, k.T, borderType=cv2.BORDER_CONSTANT).reshape(n, h, w)
    gx[:, :, [0, -1]] = 0.0
    gy[:, [0, -1], :] = 0.0  # also removes the bleed between images stacked on top of each other
    return gx, gy


@lru_cache(maxsize=8)
def _cell_keys(n: int, h: int, w: int, p: HogParams) -> np.ndarray:
    """(n*h*w,) int64: first histogram slot (image, cell, bin 0) of each pixel of n images cropped to cells."""
    r, c = np.divmod(np.arange(h * w), w)
    cell = (r // p.cell) * (w // p.cell) + c // p.cell
    return ((np.arange(n)[:, None] * ((h // p.cell) * (w // p.cell)) + cell[None]) * p.orientations).ravel()


def cell_histograms(stack: np.ndarray, p: HogParams = HogParams()) -> np.ndarray:
    """(N, cells_y, cells_x, orientations) gradient-magnitude histograms; the image is cropped to whole cells."""
    stack = np.asarray(stack, np.float32)
    n, h, w = stack.shape
    cy, cx = p.n_cells((h, w))
    hc, wc = cy * p.cell, cx * p.cell
    gx, gy = gradients(stack)
    gx = np.ascontiguousarray(gx[:, :hc, :wc]).reshape(n * hc, wc)
    gy = np.ascontiguousarray(gy[:, :hc, :wc]).reshape(n * hc, wc)
    mag, ang = cv2.cartToPolar(gx, gy, angleInDegrees=True)
    nb = p.orientations
    # Only pixels with a gradient contribute: lane masks are sparse, so bin just those.
    idx = np.flatnonzero(mag > 1e-6)
    m = mag.ravel()[idx]
    key = _cell_keys(n, hc, wc, p)[idx]
    # nb bins over 180 degrees = 2 nb bins over 360 degrees folded by `fold` (unsigned orientation).
    fold = np.array([nb - 1] + list(range(nb)) * 2 + [0], np.int64)  # bin of floor(t) + 1, t in [-0.5, 2nb)
    size = n * cy * cx * nb
    if p.interpolate:
        t = ang.ravel()[idx] * np.float32(nb / 180.0) - np.float32(0.5)  # bin coordinate, centres at integers
        s = (t + 1).astype(np.int64)  # floor(t) + 1 (t >= -0.5)
        m_hi = m * (t - (s - 1))
        hist = np.bincount(key + fold[s], m - m_hi, minlength=size)
        hist += np.bincount(key + fold[s + 1], m_hi, minlength=size)
    else:
        b = (ang.ravel()[idx] * np.float32(nb / 180.0)).astype(np.int64)
        hist = np.bincount(key + fold[b + 1], m, minlength=size)
    return hist.reshape(n, cy, cx, nb).astype(np.float32)


def block_normalise(cells: np.ndarray, p: HogParams = HogParams()) -> np.ndarray:
    """(N, cy, cx, bins) cell histograms -> (N, D) L2-Hys normalised overlapping blocks, flattened."""
    n, cy, cx, nb = cells.shape
    b = p.block
    by, bx = cy - b + 1, cx - b + 1
    if by <= 0 or bx <= 0:
        raise ValueError(f"{cy}x{cx} cells are fewer than one {b}x{b} block")
    # (N, by, bx, b, b, bins): block (i, j) holds cells (i..i+b-1, j..j+b-1), row-major.
    blocks = np.stack([np.stack([cells[:, i:i + by, j:j + bx] for j in range(b)], axis=3) for i in range(b)], axis=3)
    blocks = blocks.reshape(n, by, bx, b * b * nb)
    blocks = blocks / np.sqrt(np.sum(blocks ** 2, axis=-1, keepdims=True) + p.eps ** 2)
    np.minimum(blocks, p.clip, out=blocks)
    blocks = blocks / np.sqrt(np.sum(blocks ** 2, axis=-1, keepdims=True) + p.eps ** 2)
    return blocks.reshape(n, -1)


def hog(stack: np.ndarray, p: HogParams = HogParams()) -> np.ndarray:
    """HOG descriptors (N, D) float32 of a stack (N, H, W) (or one image (H, W) -> (1, D))."""
    stack = np.asarray(stack, np.float32)
    if stack.ndim == 2:
        stack = stack[None]
    return block_normalise(cell_histograms(stack, p), p)
