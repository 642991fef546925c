"""Render one pinhole camera of a `Scene`: RGB, z-depth, semantic-id and instance-id images.

Colours come from a per-id palette (terrain by its material layer, solids by semantic id) with
Lambert shading from the sun, a grain on the terrain, a sky gradient, a per-image gain and noise.
"""
from __future__ import annotations

import numpy as np

from .camera import SKY_HORIZON, pixel_rays, sky_colors
from .scene import Scene, cast

AMBIENT = 0.55


def render_view(scene: Scene, cam2global: np.ndarray, intrinsic: np.ndarray, size: tuple, palette: np.ndarray,
                sun: np.ndarray, rng=None, max_depth: float = 80.0, rays: np.ndarray | None = None) -> dict:
    """Images of one camera (cam2global 4x4; size (W, H)): 'rgb' (H, W, 3) uint8, 'depth' (H, W)
    float32 z-depth in m (0 = none), 'semantic' uint8, 'instance' int64, 'hit' (H, W) bool."""
    width, height = size
    rays_cam = pixel_rays(intrinsic, width, height) if rays is None else rays
    rot, origin = cam2global[:3, :3], cam2global[:3, 3]
    dirs = rays_cam @ rot.T  # camera z = 1, so t is the z-depth
    hits = cast(scene, origin, dirs, max_t=max_depth * float(np.linalg.norm(rays_cam, axis=1).max()))
    hit = np.isfinite(hits.t) & (hits.t <= max_depth)
    color_id = hits.semantic.copy()
    ground = hits.kind == 0
    if ground.any():
        p = origin + hits.t[ground, None] * dirs[ground]
        color_id[ground] = scene.terrain.lookup(scene.terrain.material, p[:, 0], p[:, 1])
        grain = (np.sin(p[:, 0] * 91.7 + p[:, 1] * 47.3) * 43758.5) % 1.0 - 0.5
    rgb = sky_colors(rays_cam, rot).astype(np.float64)
    shade = AMBIENT + (1 - AMBIENT) * np.clip(hits.normal @ sun, 0, None)
    rgb[hit] = palette[color_id[hit]] * shade[hit, None]
    if ground.any():
        rgb[ground & hit] *= 1 + 0.15 * grain[hit[ground], None]
    depth = np.where(hit, hits.t, 0.0)
    fog = (1 - np.exp(-depth / 400.0))[:, None]
    rgb = rgb * (1 - fog) + SKY_HORIZON * fog
    if rng is not None:
        rgb = rgb * rng.uniform(0.9, 1.1) + rng.normal(0, 2.5, rgb.shape)
    shape = (height, width)
    return {'rgb': np.clip(rgb, 0, 255).astype(np.uint8).reshape(height, width, 3),
            'depth': depth.astype(np.float32).reshape(shape),
            'semantic': np.where(hit, hits.semantic, 0).astype(np.uint8).reshape(shape),
            'instance': np.where(hit, hits.instance, 0).reshape(shape), 'hit': hit.reshape(shape)}
