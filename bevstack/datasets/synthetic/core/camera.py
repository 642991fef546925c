"""Pinhole-camera helpers shared by every world: pixel rays, sky gradient, box culling and bounds."""
from __future__ import annotations

import numpy as np

from bevstack.geometry import box_corners

SKY_TOP, SKY_HORIZON = np.array([96, 150, 220.0]), np.array([200, 220, 240.0])


def pixel_rays(intrinsic: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-frame ray directions (H*W, 3) with z = 1, so the ray parameter is the depth."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    return pix @ np.linalg.inv(intrinsic).T


def sky_colors(rays_cam: np.ndarray, cam2ego_rot: np.ndarray) -> np.ndarray:
    """(P, 3) float32 sky gradient of a camera's rays; the ego only yaws, so ray elevations (and
    the sky) depend on the mounting alone and are computed once per camera."""
    dirs = rays_cam @ cam2ego_rot.T
    elev = np.clip(dirs[:, 2] / np.linalg.norm(dirs, axis=1), 0, 1).astype(np.float32)[:, None]
    return (SKY_HORIZON * (1 - elev) + SKY_TOP * elev).astype(np.float32)


def cull_boxes(boxes: np.ndarray, origin: np.ndarray, rot_c2g: np.ndarray, intrinsic, size, max_dist):
    """Indices of boxes that may be visible in the camera (bounding-sphere frustum test)."""
    cam = (boxes[:, :3] - origin) @ rot_c2g  # (B, 3) in camera frame
    radius = 0.5 * np.linalg.norm(boxes[:, 3:6], axis=1)
    tan_x = size[0] / 2 / intrinsic[0, 0]
    tan_y = size[1] / 2 / intrinsic[1, 1]
    z = cam[:, 2]
    ok = (z + radius > 0.1) & (np.linalg.norm(cam, axis=1) - radius < max_dist)
    ok &= np.abs(cam[:, 0]) - radius * 1.5 < np.maximum(z, 0) * tan_x + radius
    ok &= np.abs(cam[:, 1]) - radius * 1.5 < np.maximum(z, 0) * tan_y + radius
    return np.nonzero(ok)[0]


def pixel_bounds(boxes, origin, rot_c2g, intrinsic, size) -> np.ndarray:
    """Inclusive (row0, row1, col0, col1) pixel bounds of each box's image (whole image when a
    corner lies behind the camera; empty (row1 < row0) when outside)."""
    width, height = size
    corners = (box_corners(boxes) - origin) @ rot_c2g  # (B, 8, 3) camera frame
    z = corners[..., 2]
    front = (z > 0.05).all(axis=1)
    uv = corners[..., :2] / np.maximum(z, 0.05)[..., None] * intrinsic[[0, 1], [0, 1]] + intrinsic[[0, 1], [2, 2]]
    bounds = np.stack([np.floor(uv[..., 1].min(1)), np.floor(uv[..., 1].max(1)),
                       np.floor(uv[..., 0].min(1)), np.floor(uv[..., 0].max(1))], axis=1)
    bounds[~front] = [0, height - 1, 0, width - 1]
    bounds = np.clip(bounds, -1, [height, height - 1, width, width - 1]).astype(np.int64)
    bounds[:, 0] = np.maximum(bounds[:, 0], 0)
    bounds[:, 2] = np.maximum(bounds[:, 2], 0)
    return bounds
