"""Per-cell ground layers from a labelled point cloud (seed 000 Sec. III-A step 4), vectorised:
points are sorted by (cell, z) and each cell is a segment of the sorted arrays.

min ground = the lowest point; ascending, the first gap strictly greater than `gap` gives the max
ground (the point below it) and the ceiling (the point above); no gap: max ground = the top point,
ceiling NaN; fewer than `min_points` points: invalid (NaN, class 255).  The class of a cell is the
class of its max-ground point."""
from __future__ import annotations

import numpy as np
from scipy.ndimage import minimum_filter, uniform_filter

IGNORE = 255
GAP_EPS = 1e-9  # float slack so that a gap of exactly `gap` (e.g. 2.0 - 0.5) never counts as one
UNOBSERVED_WINDOW = 5  # cells: the neighbourhood whose lowest point stands for a cell's unobserved ground


def ground_layers(cell: np.ndarray, z: np.ndarray, label: np.ndarray, n_cells: int, gap: float = 1.5,
                  min_points: int = 3) -> dict:
    """cell (N,) int in [0, n_cells), z (N,), label (N,) uint8 -> per cell (n_cells,): 'min_ground',
    'max_ground', 'ceiling' float32 (NaN = invalid / none), 'semantic' uint8 (255 = invalid),
    'count' int64 points per cell."""
    out = {'min_ground': np.full(n_cells, np.nan, np.float32), 'max_ground': np.full(n_cells, np.nan, np.float32),
           'ceiling': np.full(n_cells, np.nan, np.float32), 'semantic': np.full(n_cells, IGNORE, np.uint8),
           'count': np.zeros(n_cells, np.int64)}
    if not len(cell):
        return out
    order = np.lexsort((z, cell))
    c, zz, lab = cell[order], np.asarray(z, np.float64)[order], label[order]
    starts = np.r_[0, np.nonzero(c[1:] != c[:-1])[0] + 1]
    ends = np.r_[starts[1:], len(c)]
    seg = np.repeat(np.arange(len(starts)), ends - starts)
    gaps = np.nonzero((zz[1:] - zz[:-1] > gap + GAP_EPS) & (c[1:] == c[:-1]))[0]
    seg_with_gap, first = np.unique(seg[gaps], return_index=True)  # gaps are sorted: first per cell
    top = ends - 1
    top[seg_with_gap] = gaps[first]
    ceiling = np.full(len(starts), np.nan)
    ceiling[seg_with_gap] = zz[gaps[first] + 1]
    cells, count = c[starts], ends - starts
    ok = count >= min_points
    out['count'][cells] = count
    out['min_ground'][cells[ok]] = zz[starts[ok]]
    out['max_ground'][cells[ok]] = zz[top[ok]]
    out['ceiling'][cells[ok]] = ceiling[ok]
    out['semantic'][cells[ok]] = lab[top[ok]]
    return out


def mode_filter(semantic: np.ndarray, k: int, n_classes: int) -> np.ndarray:
    """k x k majority filter of an (H, W) uint8 class map; 255 cells neither vote nor change; a tie
    keeps the cell's own class.  k = 1 returns a copy."""
    if k < 1 or k % 2 == 0:
        raise ValueError(f'smooth={k}: the mode filter size must be an odd integer >= 1')
    sem = np.asarray(semantic)
    if k == 1:
        return sem.copy()
    valid = sem < n_classes
    onehot = (sem[None] == np.arange(n_classes)[:, None, None]) & valid[None]
    votes = uniform_filter(onehot.astype(np.float32), size=(1, k, k), mode='constant') * (k * k)
    votes += 0.5 * onehot  # the own class wins ties
    return np.where(valid, votes.argmax(0), IGNORE).astype(np.uint8)


def unobserved_ground(min_ground: np.ndarray, gap: float, window: int = UNOBSERVED_WINDOW) -> np.ndarray:
    """(H, W) bool: valid cells whose lowest point is more than `gap` above the lowest point of their
    window x window neighbourhood, i.e. only an overhang (a bridge deck, a canopy) was seen there, not the
    ground under it. The seed's rule labels them by that lowest point (an obstacle); they are counted so
    that a user can see how much of a world's labels rest on it (docs/experiments/semelev_elevation.md)."""
    finite = np.isfinite(min_ground)
    lowest = minimum_filter(np.where(finite, min_ground, np.inf), size=window, mode='constant', cval=np.inf)
    return finite & (min_ground - lowest > gap + GAP_EPS)
