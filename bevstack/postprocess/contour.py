"""DrivableContour: the seed's drivable contour extraction (shared/seeds/002, Sec. III-C).

Our reading (docs/drivable.md): contours of the drivable mask with holes (``RETR_CCOMP``; a hole
is an obstacle), the largest outer contour simplified by Douglas-Peucker (``approxPolyDP``,
eps = eps_frac x arc length), each obstacle replaced by its convex hull, region = polygon minus
hulls (shapely), its exterior points taken to ground metres by ray-plane intersection when a
plane is given, and a closed cubic B-spline fitted through them (``splprep(k=3, per=1)``).
"""
from __future__ import annotations

from typing import Dict, Optional

import cv2
import numpy as np
from scipy.interpolate import splev, splprep
from shapely.geometry import MultiPolygon, Polygon
from shapely.ops import unary_union

from bevstack.registry import POSTPROCESSORS

from .stereo import check_intrinsic


def ray_plane(pixels: np.ndarray, intrinsic, normal: np.ndarray, offset: float):
    """Pixel (u, v) -> camera-frame point on the plane n.x + d = 0 and a mask of rays that hit it
    in front of the camera."""
    k = check_intrinsic(intrinsic, 'ray_plane')
    rays = np.stack([(pixels[:, 0] + 0.5 - k[0, 2]) / k[0, 0],
                     (pixels[:, 1] + 0.5 - k[1, 2]) / k[1, 1], np.ones(len(pixels))], 1)
    denom = rays @ normal
    with np.errstate(divide='ignore', invalid='ignore'):
        t = -offset / denom
    hit = np.isfinite(t) & (t > 0)
    return rays * np.where(hit, t, 0.0)[:, None], hit


def ground_axes(normal: np.ndarray):
    """(forward, left) unit vectors in the plane: the camera's optical axis projected on it."""
    z = np.array([0.0, 0.0, 1.0])
    fwd = z - (z @ normal) * normal
    fwd /= np.linalg.norm(fwd)
    return fwd, np.cross(normal, fwd)


def closed_spline(points: np.ndarray, s: float, n_samples: int) -> Optional[np.ndarray]:
    """Closed cubic B-spline through (K, 2) points sampled at ``n_samples`` parameters, None when
    fewer than 4 distinct points."""
    keep = np.ones(len(points), bool)
    keep[1:] = np.any(np.diff(points, axis=0) != 0, axis=1)
    pts = points[keep]
    if len(pts) > 1 and np.all(pts[-1] == pts[0]):
        pts = pts[:-1]
    if len(np.unique(pts, axis=0)) < 4:
        return None
    loop = np.vstack([pts, pts[:1]])
    tck, _ = splprep([loop[:, 0], loop[:, 1]], k=3, per=1, s=s)
    x, y = splev(np.linspace(0.0, 1.0, n_samples), tck)
    return np.stack([x, y], 1)


def _largest(geom):
    if isinstance(geom, MultiPolygon):
        return max(geom.geoms, key=lambda g: g.area)
    return geom


@POSTPROCESSORS.register_module()
class DrivableContour:
    """``__call__(mask (H, W) bool, intrinsic=None, normal=None, offset=None)`` -> dict(polygon,
    contour, obstacles, region, exterior, ground, spline, spline_skipped)."""

    def __init__(self, eps_frac: float = 0.01, spline_s: float = 0.0, n_samples: int = 200,
                 min_obstacle_area: float = 4.0):
        if not 0 < eps_frac < 1:
            raise ValueError(f'DrivableContour: eps_frac must be in (0, 1), got {eps_frac}')
        self.eps_frac, self.spline_s, self.n_samples = eps_frac, spline_s, n_samples
        self.min_obstacle_area = min_obstacle_area

    def empty(self) -> Dict[str, object]:
        return dict(polygon=np.zeros((0, 2)), contour=np.zeros((0, 2)), obstacles=[], region=Polygon(),
                    exterior=np.zeros((0, 2)), ground=None, spline=None, spline_skipped=True, epsilon=0.0)

    def __call__(self, mask: np.ndarray, intrinsic=None, normal=None, offset=None) -> Dict[str, object]:
        mask = np.asarray(mask).astype(np.uint8)
        if mask.ndim != 2:
            raise ValueError(f'DrivableContour: mask must be (H, W), got {mask.shape}')
        contours, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if not contours:
            return self.empty()
        hier = hier[0]
        outer = [i for i in range(len(contours)) if hier[i][3] < 0]
        best = max(outer, key=lambda i: cv2.contourArea(contours[i]))
        contour = contours[best]
        eps = self.eps_frac * cv2.arcLength(contour, True)
        poly = cv2.approxPolyDP(contour, eps, True)[:, 0].astype(np.float64)
        hulls = [cv2.convexHull(contours[i])[:, 0].astype(np.float64)
                 for i in range(len(contours)) if hier[i][3] == best]
        hulls = [h for h in hulls if len(h) >= 3 and Polygon(h).area >= self.min_obstacle_area]
        out = dict(self.empty(), contour=contour[:, 0].astype(np.float64), polygon=poly, obstacles=hulls,
                   epsilon=eps)
        if len(poly) < 3:  # a line or a point: keep the polygon, no region or spline
            return out
        region = Polygon(poly).buffer(0)
        if hulls:
            region = region.difference(unary_union([Polygon(h) for h in hulls]))
        region = _largest(region)
        out['region'] = region
        if region.is_empty:
            return out
        exterior = np.asarray(region.exterior.coords)[:-1]
        out['exterior'] = exterior
        pts = exterior
        if normal is not None and offset is not None:
            xyz, hit = ray_plane(exterior, intrinsic, np.asarray(normal, np.float64), float(offset))
            fwd, left = ground_axes(np.asarray(normal, np.float64))
            out['ground'] = np.stack([xyz[hit] @ fwd, xyz[hit] @ left], 1)
            pts = out['ground']
        out['spline'] = closed_spline(pts, self.spline_s, self.n_samples)
        out['spline_skipped'] = out['spline'] is None
        return out
