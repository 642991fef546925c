"""LIDAR_TOP by ray casting: 32 beams (HDL-32E-like), points in the nuScenes 5-float format."""
from __future__ import annotations

import numpy as np

from bevstack.geometry import box_corners

from ..core.lidar_patterns import spinning_pattern
from ..core.raycast import cast_boxes_grid, cast_ground
from .classes import CLASS_INTENSITY
from .render import BUILDING
from .texture import GROUND_INTENSITY, GroundRaster

ELEVATIONS = np.deg2rad(np.linspace(-30.67, 10.67, 32))
N_AZIMUTH = 1084  # ~0.33 deg steps
MAX_RANGE = 70.0


BEAM_DIRS, BEAM_RING = spinning_pattern(ELEVATIONS, N_AZIMUTH)


def _azimuth_bounds(boxes, origin, lidar_yaw) -> np.ndarray:
    """Inclusive (row0, row1, col0, col1) beam-grid bounds of each box (all beams; the azimuth
    columns its corners span, or all columns when it wraps around or contains the sensor)."""
    corners = box_corners(boxes)[..., :2] - origin[:2]  # (B, 8, 2)
    centre = boxes[:, :2] - origin[:2]
    az_c = np.arctan2(centre[:, 1], centre[:, 0]) - lidar_yaw
    rel = np.arctan2(corners[..., 1], corners[..., 0]) - lidar_yaw - az_c[:, None]
    rel = (rel + np.pi) % (2 * np.pi) - np.pi
    lo = (az_c + rel.min(1) + np.pi) / (2 * np.pi) * N_AZIMUTH
    hi = (az_c + rel.max(1) + np.pi) / (2 * np.pi) * N_AZIMUTH
    lo, hi = (lo + N_AZIMUTH) % N_AZIMUTH, lo + (hi - lo)
    hi = (hi + N_AZIMUTH) % N_AZIMUTH
    full = (rel.max(1) - rel.min(1) > np.pi / 2) | (hi < lo) | \
        (np.linalg.norm(centre, axis=1) < np.linalg.norm(boxes[:, 3:5], axis=1))
    bounds = np.stack([np.zeros(len(boxes)), np.full(len(boxes), len(ELEVATIONS) - 1),
                       np.floor(lo) - 1, np.floor(hi) + 1], axis=1)
    bounds[full, 2:] = [0, N_AZIMUTH - 1]
    return np.clip(bounds, 0, [0, len(ELEVATIONS) - 1, N_AZIMUTH - 1, N_AZIMUTH - 1]).astype(np.int64)


def cast_lidar(raster: GroundRaster, origin: np.ndarray, lidar_yaw: float, boxes: np.ndarray,
               kinds: np.ndarray, rng):
    """Points (N, 5) float32 (x, y, z, intensity, ring) in the LiDAR frame and hits per box (B,)."""
    cos, sin = np.cos(lidar_yaw), np.sin(lidar_yaw)
    rot = np.array([[cos, -sin, 0], [sin, cos, 0], [0, 0, 1]])
    dirs = BEAM_DIRS @ rot.T  # global, unit length
    t_ground = cast_ground(origin, dirs, MAX_RANGE)
    near = np.nonzero(np.linalg.norm(boxes[:, :2] - origin[:2], axis=1)
                      < MAX_RANGE + 0.5 * np.linalg.norm(boxes[:, 3:5], axis=1))[0]
    near = np.r_[near[kinds[near] != BUILDING], near[kinds[near] == BUILDING]]  # agents exact, then buildings
    bounds = _azimuth_bounds(boxes[near], origin, lidar_yaw)
    t_box, box_local, _, _ = cast_boxes_grid(origin, dirs, (len(ELEVATIONS), N_AZIMUTH), boxes[near], bounds,
                                             tile=(8, 16), n_exact=int((kinds[near] != BUILDING).sum()),
                                             t_init=t_ground)
    box_first = t_box < t_ground
    t = np.where(box_first, t_box, t_ground)
    ok = t < MAX_RANGE
    on_box = box_first[ok]
    noise = rng.normal(0, 0.02, ok.sum())
    # range noise on objects points away from the sensor, so every return stays inside its box
    # (num_lidar_pts then equals the devkit's points_in_box count)
    t_ok = t[ok] + np.where(on_box, np.minimum(np.abs(noise), 0.04), noise)
    local = BEAM_DIRS[ok] * t_ok[:, None]
    intensity = np.empty(ok.sum())
    idx = near[box_local[ok][on_box]]
    intensity[on_box] = CLASS_INTENSITY[np.minimum(kinds[idx], BUILDING)]
    ground_pts = origin + t_ground[ok][~on_box, None] * dirs[ok][~on_box]
    intensity[~on_box] = GROUND_INTENSITY[raster.lookup(ground_pts[:, 0], ground_pts[:, 1])]
    intensity = np.clip(intensity + rng.normal(0, 2.0, len(intensity)), 0, 255)
    points = np.concatenate([local, intensity[:, None], BEAM_RING[ok, None].astype(np.float64)], axis=1)
    hits = np.bincount(idx, minlength=len(boxes))
    return points.astype(np.float32), hits
