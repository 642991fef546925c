"""Procedural surface texture in world coordinates: multi-octave value noise (a seeded random
lattice, smooth-step bilinear), so a surface point has the same shade in every view (stereo
matching needs that) and detail down to a few centimetres."""
from __future__ import annotations

import numpy as np

_LATTICE = np.random.default_rng(20240).random((256, 256))
OCTAVES = ((0.03, 0.45), (0.11, 0.35), (0.4, 0.2))  # (lattice spacing m, weight)


def value_noise(x: np.ndarray, y: np.ndarray, spacing: float) -> np.ndarray:
    """Smooth noise in [0, 1] with features `spacing` m apart (the lattice repeats every 256)."""
    gx, gy = np.asarray(x) / spacing, np.asarray(y) / spacing
    i, j = np.floor(gx), np.floor(gy)
    fx, fy = gx - i, gy - j
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    i, j = i.astype(np.int64) & 255, j.astype(np.int64) & 255
    i1, j1 = (i + 1) & 255, (j + 1) & 255
    lat = _LATTICE
    return ((lat[i, j] * (1 - fx) + lat[i1, j] * fx) * (1 - fy) + (lat[i, j1] * (1 - fx) + lat[i1, j1] * fx) * fy)


def grain(points: np.ndarray) -> np.ndarray:
    """Zero-mean texture (P,) in about [-0.5, 0.5] at surface points (P, 3); z shears the pattern so
    vertical faces are textured too."""
    x, y = points[:, 0] + 0.61 * points[:, 2], points[:, 1] - 0.37 * points[:, 2]
    return sum(w * value_noise(x, y, s) for s, w in OCTAVES) - 0.5
