"""PointsToDepth: sparse per-camera depth targets from the LIDAR_TOP sweep (BEVDepth-style).

The key frame's LiDAR points (``.pcd.bin``, 5 float32 per point, nuScenes layout) are moved into
the (augmented) ego frame and projected with each camera's current ``ego2img``, so the targets
follow every image and BEV augmentation before it. Each cell of a ``downsample``-strided grid keeps
the nearest point's camera depth (metres); 0 marks a cell without a point.
"""
from __future__ import annotations

import os
from typing import Any, Dict

import numpy as np

from bevstack.registry import TRANSFORMS

from ..file_io import read_points

__all__ = ['PointsToDepth', 'load_lidar_points', 'project_depth']


def load_lidar_points(path: str, sample_token: str) -> np.ndarray:
    """(N, 3) xyz in the LiDAR frame of a nuScenes ``.pcd.bin`` (x, y, z, intensity, ring)."""
    return read_points(path, sample_token, stride=5)[:, :3]


def project_depth(points_ego: np.ndarray, ego2img: np.ndarray, img_hw, downsample: int,
                  min_depth: float, max_depth: float) -> np.ndarray:
    """(N, 3) ego points, (N_cam, 4, 4) -> (N_cam, H // ds, W // ds) nearest depth per cell (0: none)."""
    h, w = (int(v) // downsample for v in img_hw)
    hom = np.concatenate([points_ego, np.ones((len(points_ego), 1))], 1)  # (N, 4)
    cam = np.einsum('cij,nj->cni', ego2img, hom)  # (N_cam, N, 4): (u d, v d, d, 1)
    depth = cam[..., 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        col = np.floor(cam[..., 0] / depth / downsample)
        row = np.floor(cam[..., 1] / depth / downsample)
    ok = (depth > min_depth) & (depth < max_depth) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    cam_idx = np.nonzero(ok)[0]
    flat = cam_idx * (h * w) + row[ok].astype(np.int64) * w + col[ok].astype(np.int64)
    d = depth[ok]
    order = np.argsort(-d)  # far first, so the nearest point of a cell is written last
    out = np.zeros(len(ego2img) * h * w, np.float32)
    out[flat[order]] = d[order]
    return out.reshape(len(ego2img), h, w)


@TRANSFORMS.register_module()
class PointsToDepth:
    """Add ``gt_depth`` (N_cam, H / downsample, W / downsample) float32; place after the image and
    BEV augmentations (it reads the final ``ego2img`` and ``bev_aug``)."""

    def __init__(self, downsample: int = 8, min_depth: float = 1.0, max_depth: float = 60.0):
        self.downsample, self.min_depth, self.max_depth = int(downsample), float(min_depth), float(max_depth)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        token = results.get('token', '?')
        for key in ('lidar_path', 'lidar2ego', 'img_shape'):
            if key not in results:
                raise KeyError(f"PointsToDepth: sample {token} has no '{key}'; it needs the dataset's "
                               f'LiDAR record and LoadMultiViewImages before it')
        pts = load_lidar_points(os.path.join(results.get('data_root', ''), results['lidar_path']), token)
        lidar2ego = np.asarray(results['lidar2ego'], np.float64)
        to_ego = np.asarray(results.get('bev_aug', np.eye(4)), np.float64) @ lidar2ego  # lidar -> augmented ego
        pts_ego = pts.astype(np.float64) @ to_ego[:3, :3].T + to_ego[:3, 3]
        results['gt_depth'] = project_depth(pts_ego, np.asarray(results['ego2img'], np.float64),
                                            results['img_shape'][0], self.downsample, self.min_depth,
                                            self.max_depth)
        return results

    def __repr__(self) -> str:
        return (f'PointsToDepth(downsample={self.downsample}, min_depth={self.min_depth}, '
                f'max_depth={self.max_depth})')
