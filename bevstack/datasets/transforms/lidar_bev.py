"""LidarBEVMask: the BEV cells holding a LiDAR point of the key frame, ``lidar_bev`` (H, W) bool: the
coarse cells of CoarseFineSampler's ``lidar`` mode (PointBeV samples where the sensor saw something)."""
from __future__ import annotations

import os
from typing import Any, Dict, Sequence

import numpy as np

from bevstack.registry import TRANSFORMS

from .points_depth import load_lidar_points


def lidar_bev_mask(points_ego: np.ndarray, pc_range: Sequence[float], bev_size: Sequence[int]) -> np.ndarray:
    """(N, 3) ego points -> (H, W) bool, rows along +x from x_min, columns along +y from y_min
    (bevstack's raster convention); points outside ``pc_range`` (z included) are left out."""
    x0, y0, z0, x1, y1, z1 = (float(v) for v in pc_range)
    h, w = (int(v) for v in bev_size)
    row = np.floor((points_ego[:, 0] - x0) / (x1 - x0) * h)
    col = np.floor((points_ego[:, 1] - y0) / (y1 - y0) * w)
    ok = (row >= 0) & (row < h) & (col >= 0) & (col < w) & (points_ego[:, 2] >= z0) & (points_ego[:, 2] <= z1)
    mask = np.zeros(h * w, bool)
    mask[row[ok].astype(np.int64) * w + col[ok].astype(np.int64)] = True
    return mask.reshape(h, w)


@TRANSFORMS.register_module()
class LidarBEVMask:
    """Add ``lidar_bev`` (H, W) bool from the sample's ``lidar_path`` / ``lidar2ego`` (the dataset's
    LiDAR record); place after the BEV augmentations (it reads the final ``bev_aug``)."""

    def __init__(self, pc_range: Sequence[float], bev_size: Sequence[int]):
        if len(pc_range) != 6 or len(bev_size) != 2:
            raise ValueError(f'LidarBEVMask: pc_range needs 6 values and bev_size 2; got pc_range={pc_range}, '
                             f'bev_size={bev_size}')
        self.pc_range, self.bev_size = tuple(float(v) for v in pc_range), tuple(int(v) for v in bev_size)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        token = results.get('token', '?')
        for key in ('lidar_path', 'lidar2ego'):
            if results.get(key) is None:
                raise KeyError(f"LidarBEVMask: sample {token} has no '{key}': its key frame has no LIDAR_TOP "
                               "(a robot world made with lidar=False) or the dataset does not read it")
        pts = load_lidar_points(os.path.join(results.get('data_root', ''), results['lidar_path']), token)
        to_ego = np.asarray(results.get('bev_aug', np.eye(4)), np.float64) @ np.asarray(results['lidar2ego'], np.float64)
        pts_ego = pts.astype(np.float64) @ to_ego[:3, :3].T + to_ego[:3, 3]
        results['lidar_bev'] = lidar_bev_mask(pts_ego, self.pc_range, self.bev_size)
        return results

    def __repr__(self) -> str:
        return f'LidarBEVMask(pc_range={self.pc_range}, bev_size={self.bev_size})'
