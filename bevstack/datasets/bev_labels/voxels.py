"""Voxel downsampling of a labelled point cloud: one point per occupied voxel at the mean of its
points, with the majority label; accumulated batch by batch so that a trajectory's clouds are
never held at once."""
from __future__ import annotations

import numpy as np

_OFF = 1 << 20     # voxel index offset per axis: +-2^20 voxels (52 km at 5 cm)
_BITS = 21


def voxel_keys(points: np.ndarray, size: float) -> np.ndarray:
    """(N,) int64 key of the voxel holding each point."""
    idx = np.floor(points / size).astype(np.int64) + _OFF
    return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2]


def _reduce(keys, sums, counts, votes):
    """Merge rows of equal key: summed coordinates (K, 3), point counts (K,), label votes (K, L)."""
    uniq, inv = np.unique(keys, return_inverse=True)
    n = len(uniq)
    sums = np.stack([np.bincount(inv, weights=sums[:, a], minlength=n) for a in range(3)], 1)
    counts = np.bincount(inv, weights=counts, minlength=n)
    votes = np.stack([np.bincount(inv, weights=votes[:, k], minlength=n) for k in range(votes.shape[1])], 1)
    return uniq, sums, counts, votes


class VoxelAccumulator:
    """`add(points (N, 3), labels (N,) in [0, n_labels))` per batch; `result()` -> points (V, 3),
    labels (V,) uint8 (majority; ties to the lower label)."""

    def __init__(self, size: float, n_labels: int):
        if size <= 0:
            raise ValueError(f'voxel size {size}: must be > 0 m')
        self.size, self.n_labels = float(size), int(n_labels)
        self._parts = []

    def add(self, points: np.ndarray, labels: np.ndarray) -> None:
        if not len(points):
            return
        uniq, inv = np.unique(voxel_keys(points, self.size), return_inverse=True)
        n, p = len(uniq), points.astype(np.float64)
        sums = np.stack([np.bincount(inv, weights=p[:, a], minlength=n) for a in range(3)], 1)
        votes = np.bincount(inv * self.n_labels + labels.astype(np.int64), minlength=n * self.n_labels)
        self._parts.append((uniq, sums, np.bincount(inv, minlength=n).astype(np.float64),
                            votes.reshape(n, self.n_labels).astype(np.float64)))

    def result(self):
        if not self._parts:
            return np.zeros((0, 3)), np.zeros(0, np.uint8)
        keys, sums, counts, votes = (np.concatenate(v) for v in zip(*self._parts))
        _, sums, counts, votes = _reduce(keys, sums, counts, votes)
        return sums / counts[:, None], votes.argmax(1).astype(np.uint8)
