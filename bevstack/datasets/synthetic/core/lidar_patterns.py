"""LiDAR scan patterns (unit directions in the sensor frame) and ray casting of a `Scene` with them."""
from __future__ import annotations

import numpy as np

from .scene import Scene, cast

# R2 low-discrepancy sequence constants (M. Roberts 2018, "The unreasonable effectiveness of
# quasirandom sequences"): g = 1.32471795724 is the plastic number.
_R2 = np.array([1 / 1.32471795724474602596, 1 / 1.32471795724474602596 ** 2])
MID360_FOV_DEG = (-7.0, 52.0)
MID360_POINTS = 20000  # per 0.1 s frame (200k points/s)


def spinning_pattern(elevations: np.ndarray, n_azimuth: int):
    """A spinning multi-beam LiDAR: directions (E * n_azimuth, 3) beam-major, and the ring index."""
    az = np.linspace(-np.pi, np.pi, n_azimuth, endpoint=False)
    el, az = np.meshgrid(elevations, az, indexing='ij')
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    ring = np.broadcast_to(np.arange(len(elevations))[:, None], el.shape).ravel()
    return dirs, ring


def mid360_pattern(frame: int, n_points: int = MID360_POINTS, fov_deg=MID360_FOV_DEG):
    """A Livox MID-360-like non-repetitive pattern: 360 deg azimuth x fov_deg elevation, uniform in
    solid angle, frame k continuing the quasirandom sequence where frame k - 1 stopped (so the
    coverage keeps filling in). Returns directions (n_points, 3) and a point index (as 'ring')."""
    g = np.arange(n_points, dtype=np.float64) + int(frame) * n_points + 1
    u = (0.5 + g[:, None] * _R2[None]) % 1.0
    az = 2 * np.pi * u[:, 0] - np.pi
    s_lo, s_hi = np.sin(np.deg2rad(fov_deg[0])), np.sin(np.deg2rad(fov_deg[1]))
    sin_el = s_lo + (s_hi - s_lo) * u[:, 1]
    cos_el = np.sqrt(1 - sin_el ** 2)
    dirs = np.stack([cos_el * np.cos(az), cos_el * np.sin(az), sin_el], -1)
    return dirs, np.arange(n_points) % 4  # the MID-360 scans with 4 laser lines


def cast_points(scene: Scene, sensor2global: np.ndarray, dirs: np.ndarray, rng, sigma: float = 0.02,
                max_range: float = 70.0):
    """Returns of unit sensor-frame rays: points (N, 3) in the sensor frame with Gaussian range
    noise truncated at 3 sigma, their semantic (N,) and instance (N,) ids, and the kept-ray mask."""
    rot, origin = sensor2global[:3, :3], sensor2global[:3, 3]
    hits = cast(scene, origin, dirs @ rot.T, max_t=max_range)
    ok = np.isfinite(hits.t)
    noise = np.clip(rng.normal(0.0, sigma, int(ok.sum())), -3 * sigma, 3 * sigma) if sigma > 0 else 0.0
    points = dirs[ok] * (hits.t[ok] + noise)[:, None]
    return points, hits.semantic[ok], hits.instance[ok], ok
