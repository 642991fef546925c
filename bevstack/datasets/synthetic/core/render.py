"""Render one pinhole camera of a `Scene`: RGB, z-depth, semantic-id and instance-id images.

Colours come from a per-id palette (terrain by its material layer, solids by semantic id) with
Lambert shading from the sun (terrain by its shading normals, `HeightField.shade_heights`), a
world-space texture (the same in every view), a sky gradient, fog,
a gain (pass one per key frame to keep a stereo pair's exposure equal) and pixel noise.
"""
from __future__ import annotations

import numpy as np

from .camera import SKY_HORIZON, pixel_rays, sky_colors
from .scene import Scene, cast
from .textures import grain

AMBIENT = 0.55
TEXTURE = {True: 0.5, False: 0.25}  # texture contrast on terrain / on solids


def render_view(scene: Scene, cam2global: np.ndarray, intrinsic: np.ndarray, size: tuple, palette: np.ndarray,
                sun: np.ndarray, rng=None, max_depth: float = 80.0, rays: np.ndarray | None = None,
                gain: float | None = None) -> dict:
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
    p = origin + hits.t[hit, None] * dirs[hit]
    if ground.any():
        on_ground = ground[hit]
        color_id[ground & hit] = scene.terrain.lookup(scene.terrain.material, p[on_ground, 0], p[on_ground, 1])
    rgb = sky_colors(rays_cam, rot).astype(np.float64)
    normal = hits.normal[hit]
    if ground.any() and getattr(scene.terrain, 'shade_heights', None) is not None:
        normal[on_ground] = scene.terrain.shading_normal(p[on_ground, 0], p[on_ground, 1])
    shade = AMBIENT + (1 - AMBIENT) * np.clip(normal @ sun, 0, None)
    contrast = np.where(ground[hit], TEXTURE[True], TEXTURE[False])
    rgb[hit] = palette[color_id[hit]] * (shade * (1 + contrast * grain(p)))[:, None]
    depth = np.where(hit, hits.t, 0.0)
    fog = (1 - np.exp(-depth / 400.0))[:, None]
    rgb = rgb * (1 - fog) + SKY_HORIZON * fog
    if gain is None and rng is not None:
        gain = rng.uniform(0.9, 1.1)
    if gain is not None:
        rgb = rgb * gain
    if rng is not None:
        rgb = rgb + rng.normal(0, 2.5, rgb.shape)
    shape = (height, width)
    return {'rgb': np.clip(rgb, 0, 255).astype(np.uint8).reshape(height, width, 3),
            'depth': depth.astype(np.float32).reshape(shape),
            'semantic': np.where(hit, hits.semantic, 0).astype(np.uint8).reshape(shape),
            'instance': np.where(hit, hits.instance, 0).reshape(shape), 'hit': hit.reshape(shape)}
