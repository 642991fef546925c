"""StereoDepth: depth of the left image of a rectified pair by cv2 StereoSGBM (Z = f B / d), or the
ground-truth depth (``source='gt'``); ``back_project`` lifts pixels to camera-frame points."""
from __future__ import annotations

from typing import Optional, Tuple

import cv2
import numpy as np

from bevstack.registry import POSTPROCESSORS


def check_intrinsic(intrinsic, where: str) -> np.ndarray:
    if intrinsic is None:
        raise ValueError(f'{where}: the camera intrinsics are missing; pass the 3x3 matrix K '
                         '(calibrated_sensor.camera_intrinsic)')
    k = np.asarray(intrinsic, dtype=np.float64)
    if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f'{where}: intrinsics must be a finite 3x3 matrix with positive focal '
                         f'lengths, got {k.tolist()}')
    return k


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """NaN, inf and <= 0 depths are invalid (no return / no match)."""
    return np.isfinite(depth) & (depth > 0)


def back_project(depth: np.ndarray, intrinsic, mask: Optional[np.ndarray] = None,
                 stride: int = 1) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) of the pixels in ``mask`` (every ``stride``-th row and column)
    with valid depth, and their (rows, cols). Pixel centres at +0.5 as the renderer."""
    k = check_intrinsic(intrinsic, 'back_project')
    keep = valid_depth(depth)
    if mask is not None:
        keep &= mask
    if stride > 1:
        sub = np.zeros_like(keep)
        sub[::stride, ::stride] = True
        keep &= sub
    v, u = np.nonzero(keep)
    z = depth[v, u].astype(np.float64)
    x = (u + 0.5 - k[0, 2]) / k[0, 0] * z
    y = (v + 0.5 - k[1, 2]) / k[1, 1] * z
    return np.stack([x, y, z], 1), v, u


@POSTPROCESSORS.register_module()
class StereoDepth:
    """``__call__(left, right, intrinsic, baseline)`` -> (H, W) float32 metres, 0 where no match.

    ``source='gt'`` returns the given ``gt_depth`` (a depth sensor, or the synthetic world's GT).
    """

    def __init__(self, source: str = 'sgbm', num_disparities: int = 64, block_size: int = 5,
                 min_disparity: int = 0, uniqueness_ratio: int = 5, min_valid_disparity: float = 1.0):
        if source not in ('sgbm', 'gt'):
            raise ValueError(f"StereoDepth: source must be 'sgbm' or 'gt', got {source!r}")
        if num_disparities % 16:
            raise ValueError(f'StereoDepth: num_disparities must be a multiple of 16, got {num_disparities}')
        self.source, self.min_valid_disparity = source, min_valid_disparity
        bs = block_size
        self.sgbm = cv2.StereoSGBM_create(minDisparity=min_disparity, numDisparities=num_disparities,
                                          blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
                                          uniquenessRatio=uniqueness_ratio)

    def __call__(self, left=None, right=None, intrinsic=None, baseline: Optional[float] = None,
                 gt_depth: Optional[np.ndarray] = None) -> np.ndarray:
        if self.source == 'gt':
            if gt_depth is None:
                raise ValueError("StereoDepth(source='gt'): gt_depth is missing")
            return np.asarray(gt_depth, np.float32)
        k = check_intrinsic(intrinsic, 'StereoDepth')
        if baseline is None or not np.isfinite(baseline) or baseline <= 0:
            raise ValueError(f'StereoDepth: the stereo baseline is missing or not positive ({baseline!r}); '
                             'pass the distance between the two camera centres in metres')
        if left is None or right is None or left.shape != right.shape:
            raise ValueError(f'StereoDepth: left and right images must both be given with one shape, got '
                             f'{None if left is None else left.shape} and {None if right is None else right.shape}')
        gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) if im.ndim == 3 else im for im in (left, right)]
        disp = self.sgbm.compute(gray[0], gray[1]).astype(np.float32) / 16.0  # fixed point 4 bits
        ok = disp > self.min_valid_disparity
        depth = np.zeros_like(disp)
        depth[ok] = k[0, 0] * baseline / disp[ok]
        return depth
