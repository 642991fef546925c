"""Global BEV augmentation (rotate about +z, scale, flip) applied to every ego-frame target."""
from __future__ import annotations

import random
from typing import Any, Dict

import cv2
import numpy as np

from bevstack.geometry import bev_aug_matrix, boxes_bev_affine, transform_points
from bevstack.registry import TRANSFORMS

from .image_aug import rand_uniform


def bev_pixel_affine(bev_range, resolution: float) -> np.ndarray:
    """3x3 map from ego (x, y, 1) to cv2 raster coordinates (col, row, 1) (integers = centres)."""
    x_min, y_min = bev_range[0], bev_range[1]
    return np.array([[0.0, 1 / resolution, -y_min / resolution - 0.5],
                     [1 / resolution, 0.0, -x_min / resolution - 0.5], [0, 0, 1.0]])


def warp_bev_raster(raster: np.ndarray, aug: np.ndarray, bev_range, resolution: float):
    """Resample (C, H, W) rasters so that content at ego point p moves to ``aug @ p`` (nearest)."""
    to_pix = bev_pixel_affine(bev_range, resolution)
    aug2d = np.eye(3)
    aug2d[:2, :2], aug2d[:2, 2] = aug[:2, :2], aug[:2, 3]
    mat = to_pix @ aug2d @ np.linalg.inv(to_pix)
    chans, rows, cols = raster.shape
    warped = [cv2.warpAffine(np.ascontiguousarray(raster[c]), mat[:2], (cols, rows),
                             flags=cv2.INTER_NEAREST, borderValue=0) for c in range(chans)]
    return np.stack(warped).astype(raster.dtype) if chans else raster.copy()


def apply_bev_aug(results: Dict[str, Any], aug: np.ndarray) -> Dict[str, Any]:
    """Apply the 4x4 BEV augmentation ``aug`` (ego -> augmented ego) to boxes, velocities,
    trajectories, ``ego2img``, LiDAR ``points`` (x, y, z first), footprint rings ``gt_polygons``
    and an already drawn ``gt_map``; compose it into ``bev_aug``."""
    lin = aug[:2, :2]
    if 'points' in results:
        pts = np.array(results['points'], copy=True)
        pts[:, :3] = transform_points(aug, pts[:, :3])
        results['points'] = pts
    if 'gt_polygons' in results:
        results['gt_polygons'] = [[ring @ lin.T + aug[:2, 3] for ring in poly] for poly in results['gt_polygons']]
    if 'gt_boxes' in results:
        results['gt_boxes'] = boxes_bev_affine(results['gt_boxes'], aug)
    for key in ('gt_traj', 'gt_past'):
        if key in results:  # (M, T, 2) offsets: only the linear part acts on them
            results[key] = np.asarray(results[key], dtype=np.float64) @ lin.T
    if 'ego2img' in results:
        results['ego2img'] = np.asarray(results['ego2img']) @ np.linalg.inv(aug)
    if 'gt_map' in results:
        meta = results['map_meta']
        results['gt_map'] = warp_bev_raster(results['gt_map'], aug, meta['bev_range'],
                                            meta['resolution'])
    results['bev_aug'] = aug @ np.asarray(results.get('bev_aug', np.eye(4)))
    return results


@TRANSFORMS.register_module()
class GlobalRotScaleFlipBEV:
    """Random global rotation (radians), uniform scale and x/y flips of the BEV scene.

    Put it before :class:`MapRasterizer` (which then draws the map in the augmented frame
    exactly); a map drawn earlier is resampled (nearest).  Defaults follow BEVerse.
    """

    def __init__(self, rot_range=(-0.3927, 0.3927), scale_range=(0.95, 1.05),
                 flip_x_prob: float = 0.5, flip_y_prob: float = 0.5):
        self.rot_range, self.scale_range = tuple(rot_range), tuple(scale_range)
        self.flip_x_prob, self.flip_y_prob = flip_x_prob, flip_y_prob

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        aug = bev_aug_matrix(rotation=rand_uniform(*self.rot_range),
                             scale=rand_uniform(*self.scale_range),
                             flip_x=random.random() < self.flip_x_prob,
                             flip_y=random.random() < self.flip_y_prob)
        return apply_bev_aug(results, aug)

    def __repr__(self) -> str:
        return (f'GlobalRotScaleFlipBEV(rot_range={self.rot_range}, scale_range='
                f'{self.scale_range}, flip_x_prob={self.flip_x_prob}, '
                f'flip_y_prob={self.flip_y_prob})')
