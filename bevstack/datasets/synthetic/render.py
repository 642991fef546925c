"""Camera rendering: one ray per pixel against the ground raster and the boxes (z-buffered).

Objects are shaded solids with class colours; vehicles get dark windows, a light front and a
red back (so orientation is visible), pedestrians a head, cones a white band, buildings window
rows.  Distance fog, a per-image gain and pixel noise add mild lighting variation.
"""
from __future__ import annotations

import numpy as np

from . import classes as C
from bevstack.geometry import box_corners

from .raycast import cast_boxes_grid, cast_ground, face_normals
from .texture import GROUND_COLOR, GroundRaster

BUILDING = len(C.CLASS_COLOR)  # kind index of buildings
KIND_COLOR = np.concatenate([C.CLASS_COLOR, C.BUILDING_COLOR[None]])
WINDOWED = np.array([1, 1, 1, 0, 1, 0, 0, 0, 0, 0, 0], dtype=bool)  # car, truck, bus, constr.
ORIENTED = np.array([1, 1, 1, 1, 1, 0, 1, 1, 0, 0, 0], dtype=bool)  # front/back tinted
SKY_TOP, SKY_HORIZON = np.array([96, 150, 220.0]), np.array([200, 220, 240.0])
MAX_GROUND = 250.0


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


def _object_colors(boxes, kinds, idx, face, hit_xyz, sun):
    """Shaded colours (N, 3) of box hits: class colour, face lighting and class details
    (a white headlight band at the front and a red one at the back show the heading)."""
    kind = kinds[idx]
    color = KIND_COLOR[kind].copy()
    normal = face_normals(boxes, idx, face)
    shade = 0.62 + 0.38 * np.clip(normal @ sun, 0, None)
    rel_z = hit_xyz[:, 2] / np.maximum(boxes[idx, 5], 1e-3)  # height above ground / box height
    side = face < 4
    front, back = face == 1, face == 0
    band = ORIENTED[kind] & (rel_z > 0.2) & (rel_z < 0.42)  # headlight / tail-light band
    color[band & front] = [250, 250, 235]
    color[band & back] = [200, 20, 20]
    windows = WINDOWED[kind] & side & (rel_z > 0.58) & (rel_z < 0.92)
    color[windows] *= 0.3
    ped_head = (kind == C.class_index('pedestrian')) & (rel_z > 0.86)
    color[ped_head] = [224, 172, 140]
    cone_band = (kind == C.class_index('traffic_cone')) & (rel_z > 0.62) & (rel_z < 0.8)
    color[cone_band] = 245
    barrier_band = (kind == C.class_index('barrier')) & (rel_z > 0.65) & (rel_z < 0.85) & side
    color[barrier_band] = [210, 40, 40]
    floors = (kind == BUILDING) & side & ((hit_xyz[:, 2] % 3.2) > 1.1) & ((hit_xyz[:, 2] % 3.2) < 2.3)
    color[floors] = [70, 85, 105]
    return color * shade[:, None]


def render_camera(raster: GroundRaster, origin, rot_c2g, intrinsic, size, boxes, kinds, sun, rng,
                  rays=None, sky=None, max_dist: float = 120.0):
    """Render one camera.  Returns rgb (H, W, 3) uint8, depth (H, W) float32 (0 = sky),
    semantic (H, W) uint8, visible pixels per box (B,) and crossing pixels per box (B,)."""
    width, height = size
    rays_cam = pixel_rays(intrinsic, width, height) if rays is None else rays
    dirs = rays_cam @ rot_c2g.T  # (P, 3) global, camera-z = 1
    t_ground = cast_ground(origin, dirs, MAX_GROUND)
    keep = cull_boxes(boxes, origin, rot_c2g, intrinsic, size, max_dist)
    keep = np.r_[keep[kinds[keep] != BUILDING], keep[kinds[keep] == BUILDING]]  # agents first
    bounds = pixel_bounds(boxes[keep], origin, rot_c2g, intrinsic, size)
    t_box, box_local, face, crossing_local = cast_boxes_grid(
        origin, dirs, (height, width), boxes[keep], bounds, n_exact=int((kinds[keep] != BUILDING).sum()),
        t_init=t_ground)
    box_first = t_box < t_ground
    n_pix = len(dirs)
    sem = np.zeros(n_pix, dtype=np.uint8)
    rgb = (sky_colors(rays_cam, rot_c2g) if sky is None else sky).copy()  # (P, 3) float32
    # ground
    g = np.isfinite(t_ground) & ~box_first
    pts = origin + t_ground[g, None] * dirs[g]
    labels = raster.lookup(pts[:, 0], pts[:, 1])
    grain = (np.sin(pts[:, 0] * 91.7 + pts[:, 1] * 47.3) * 43758.5) % 1.0 - 0.5
    rgb[g] = GROUND_COLOR[labels] * (1 + 0.08 * grain[:, None])
    sem[g] = labels
    # objects
    b = box_first
    idx = keep[box_local[b]]
    hit = origin + t_box[b, None] * dirs[b]
    rgb[b] = _object_colors(boxes, kinds, idx, face[b], hit, sun)
    sem[b] = np.where(kinds[idx] == BUILDING, 20, 10 + kinds[idx])
    depth = np.where(b, t_box, np.where(g, t_ground, 0.0))
    fog = (1 - np.exp(-depth.astype(np.float32) / 600.0))[:, None]
    rgb = rgb * (1 - fog) + SKY_HORIZON.astype(np.float32) * fog
    rgb *= np.float32(rng.uniform(0.85, 1.15))
    rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(3.0)
    visible = np.bincount(idx, minlength=len(boxes))
    crossing = np.zeros(len(boxes), dtype=np.int64)
    crossing[keep] = crossing_local
    return (np.clip(rgb, 0, 255).astype(np.uint8).reshape(height, width, 3),
            depth.astype(np.float32).reshape(height, width), sem.reshape(height, width), visible, crossing)
