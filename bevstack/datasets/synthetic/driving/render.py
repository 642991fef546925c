"""Camera rendering: one ray per pixel against the ground raster and the boxes (z-buffered).

Objects are shaded solids with class colours; vehicles get dark windows, a light front and a
red back (so orientation is visible), pedestrians a head, cones a white band, buildings window
rows.  Distance fog, a per-image gain and pixel noise add mild lighting variation.
"""
from __future__ import annotations

import numpy as np

from ..core.camera import SKY_HORIZON, cull_boxes, pixel_bounds, pixel_rays, sky_colors  # noqa: F401
from ..core.raycast import cast_boxes_grid, cast_ground, face_normals
from . import classes as C
from .texture import GROUND_COLOR, GroundRaster

BUILDING = len(C.CLASS_COLOR)  # kind index of buildings
KIND_COLOR = np.concatenate([C.CLASS_COLOR, C.BUILDING_COLOR[None]])
WINDOWED = np.array([1, 1, 1, 0, 1, 0, 0, 0, 0, 0, 0], dtype=bool)  # car, truck, bus, constr.
ORIENTED = np.array([1, 1, 1, 1, 1, 0, 1, 1, 0, 0, 0], dtype=bool)  # front/back tinted
MAX_GROUND = 250.0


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
