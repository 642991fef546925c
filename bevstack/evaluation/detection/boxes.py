"""Column arrays of global-frame boxes: the one representation every detection metric step uses."""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Optional, Sequence

import numpy as np

from bevstack.constants import ATTRIBUTES, DETECTION_CLASSES

CLASS_INDEX = {name: i for i, name in enumerate(DETECTION_CLASSES)}
ATTR_INDEX = {name: i for i, name in enumerate(ATTRIBUTES)}
ATTR_INDEX[''] = -1


@dataclass
class DetBoxes:
    """N boxes in the global frame, ordered by sample then by their order inside the sample.

    ``sample_idx`` indexes a list of sample tokens kept by the owner; ``labels`` index
    ``DETECTION_CLASSES``; ``attrs`` index ``ATTRIBUTES`` (-1: no attribute); ``scores`` is set
    for predictions; ``num_pts`` (lidar + radar points) is -1 for predictions.
    """

    sample_idx: np.ndarray   # (N,) int64
    labels: np.ndarray       # (N,) int64
    translation: np.ndarray  # (N, 3) float64
    size: np.ndarray         # (N, 3) float64, wlh
    yaw: np.ndarray          # (N,) float64
    velocity: np.ndarray     # (N, 2) float64, may hold NaN
    attrs: np.ndarray        # (N,) int64
    scores: Optional[np.ndarray] = None  # (N,) float64
    num_pts: Optional[np.ndarray] = None  # (N,) int64

    def __post_init__(self):
        n = len(self.sample_idx)
        if self.num_pts is None:
            self.num_pts = np.full(n, -1, dtype=np.int64)
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None and len(value) != n:
                raise ValueError(f'DetBoxes.{f.name} has {len(value)} rows, expected {n}')

    def __len__(self) -> int:
        return len(self.sample_idx)

    def take(self, index: np.ndarray) -> 'DetBoxes':
        """Rows selected by a boolean mask or an index array (order kept)."""
        return replace(self, **{f.name: getattr(self, f.name)[index] for f in fields(self)
                                if getattr(self, f.name) is not None})

    @staticmethod
    def empty(with_scores: bool = True) -> 'DetBoxes':
        z = np.zeros(0)
        zi = np.zeros(0, dtype=np.int64)
        return DetBoxes(zi, zi, np.zeros((0, 3)), np.zeros((0, 3)), z, np.zeros((0, 2)), zi,
                        z.copy() if with_scores else None)

    @staticmethod
    def concat(parts: Sequence['DetBoxes']) -> 'DetBoxes':
        if not parts:
            return DetBoxes.empty()
        kw = {}
        for f in fields(DetBoxes):
            vals = [getattr(p, f.name) for p in parts]
            kw[f.name] = None if any(v is None for v in vals) else np.concatenate(vals)
        return DetBoxes(**kw)

    @staticmethod
    def from_quaternions(sample_idx, labels, translation, size, rotation, velocity, attrs,
                         scores=None, num_pts=None) -> 'DetBoxes':
        """Build from nuScenes-style (w, x, y, z) rotations; yaw as the devkit's quaternion_yaw."""
        rotation = np.asarray(rotation, dtype=np.float64).reshape(-1, 4)
        return DetBoxes(np.asarray(sample_idx, dtype=np.int64), np.asarray(labels, dtype=np.int64),
                        np.asarray(translation, dtype=np.float64).reshape(-1, 3),
                        np.asarray(size, dtype=np.float64).reshape(-1, 3),
                        quaternion_yaw(rotation),
                        np.asarray(velocity, dtype=np.float64).reshape(-1, 2),
                        np.asarray(attrs, dtype=np.int64),
                        None if scores is None else np.asarray(scores, dtype=np.float64),
                        None if num_pts is None else np.asarray(num_pts, dtype=np.int64))


def quaternion_yaw(rotation: np.ndarray) -> np.ndarray:
    """(N, 4) -> (N,) yaw as the devkit's ``quaternion_yaw(Quaternion(q))``: pyquaternion leaves a
    zero quaternion unnormalised, its rotation matrix is zero and ``arctan2(0, 0)`` gives yaw 0.

    ``arctan2(R[1, 0], R[0, 0])`` of the normalised quaternion's rotation matrix, the two entries
    computed by the same expressions (and the same ``np.linalg.norm``) as
    ``geometry.quat_to_matrix``, so equal bit for bit to ``geometry.quat_to_yaw`` without the
    other seven entries."""
    if not len(rotation):
        return np.zeros(0)
    norm = np.linalg.norm(rotation, axis=-1, keepdims=True)
    zero = norm[:, 0] == 0
    if zero.any():
        norm = np.where(zero[:, None], 1.0, norm)  # q = 0 there: yaw 0, overwritten below anyway
    with np.errstate(invalid='ignore'):
        q = rotation / norm
        w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        yaw = np.arctan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z))
    yaw[zero] = 0.0
    return yaw


@dataclass
class RackBoxes:
    """Bicycle-rack boxes (global frame) per sample, used by the bike-rack filter."""

    sample_idx: np.ndarray   # (R,) int64
    translation: np.ndarray  # (R, 3)
    size: np.ndarray         # (R, 3) wlh
    rotation: np.ndarray     # (R, 4) quaternion (w, x, y, z)

    @staticmethod
    def empty() -> 'RackBoxes':
        return RackBoxes(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)))
