"""Load a LiDAR scan (``.bin`` / ``.pcd.bin`` float32 rows) and the true BEV footprints of its instances.

``LoadLidarPoints`` checks the file (its size must be a multiple of the point stride), drops non-finite and
out-of-range points and counts them; ``LoadFootprints`` reads ``samples/BEV_FOOTPRINT/<instance token>.json``
(global frame) and moves the rings into the scan's LiDAR frame.
"""
from __future__ import annotations

import json
import os
from typing import Any, Dict, Optional, Sequence

import numpy as np

from bevstack.geometry import invert_transform, transform_points
from bevstack.registry import TRANSFORMS

from ..errors import DataError, SampleLoadError

POINT_STRIDES = (4, 5)  # x, y, z, intensity (KITTI) [, ring / line (nuScenes, the indoor world)]
FOOTPRINT_DIR = 'samples/BEV_FOOTPRINT'


def read_points(path: str, load_dim: int, token: str = '') -> np.ndarray:
    """(N, load_dim) float32 rows of a ``.bin``; a size that is no multiple of the stride is named."""
    if not os.path.isfile(path):
        raise SampleLoadError(f'LiDAR scan {path} of sample {token} does not exist', token, path)
    size = os.path.getsize(path)
    if size % (4 * load_dim):
        raise SampleLoadError(f'LiDAR scan {path}: {size} bytes is no multiple of the point stride {load_dim} '
                              f'float32 ({4 * load_dim} bytes); set LoadLidarPoints(load_dim=...) to the file\'s '
                              f'stride, {" or ".join(map(str, POINT_STRIDES))} floats', token, path)
    return np.fromfile(path, dtype=np.float32).reshape(-1, load_dim)


def in_range(xyz: np.ndarray, point_cloud_range: Sequence[float]) -> np.ndarray:
    """(N,) points with min <= coordinate < max on all three axes (the encoder's floor rule)."""
    lo, hi = np.asarray(point_cloud_range[:3]), np.asarray(point_cloud_range[3:6])
    return ((xyz >= lo) & (xyz < hi)).all(1)


def drop_points(results: Dict[str, Any], points: np.ndarray, point_cloud_range=None) -> Dict[str, Any]:
    """Keep the finite (and in-range) rows as ``points``; add the dropped counts to ``points_dropped``."""
    finite = np.isfinite(points).all(1)
    ok = finite & (in_range(points[:, :3], point_cloud_range) if point_cloud_range else True)
    counts = results.setdefault('points_dropped', dict(nonfinite=0, out_of_range=0))
    counts['nonfinite'] += int((~finite).sum())
    counts['out_of_range'] += int((finite & ~ok).sum())
    results['points'] = np.ascontiguousarray(points[ok])
    return results


@TRANSFORMS.register_module()
class PointsRangeFilter:
    """Drop (and count in ``points_dropped``) the points outside ``point_cloud_range``: put it after the
    augmentations, so points that a rotation brings into range are kept."""

    def __init__(self, point_cloud_range: Sequence[float]):
        self.point_cloud_range = tuple(point_cloud_range)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        return drop_points(results, np.asarray(results['points']), self.point_cloud_range)

    def __repr__(self) -> str:
        return f'PointsRangeFilter(point_cloud_range={self.point_cloud_range})'


@TRANSFORMS.register_module()
class LoadLidarPoints:
    """``results['lidar_path']`` (relative to ``data_root``) -> ``points`` (N, len(use_dims)) float32.

    ``load_dim`` is the file's stride (4 or 5 floats); rows with a non-finite value, and with a
    ``point_cloud_range`` the points outside it, are dropped and counted in ``results['points_dropped']``
    (``{'nonfinite': n, 'out_of_range': m}``)."""

    def __init__(self, load_dim: int = 5, use_dims: Sequence[int] = (0, 1, 2, 3),
                 point_cloud_range: Optional[Sequence[float]] = None):
        if load_dim not in POINT_STRIDES:
            raise ValueError(f'LoadLidarPoints load_dim={load_dim}: a scan has {POINT_STRIDES} floats per point')
        if not use_dims or max(use_dims) >= load_dim or min(use_dims) < 0:
            raise ValueError(f'LoadLidarPoints use_dims={tuple(use_dims)} must index the {load_dim} columns')
        self.load_dim, self.use_dims = load_dim, tuple(int(d) for d in use_dims)
        self.point_cloud_range = None if point_cloud_range is None else tuple(point_cloud_range)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        path = os.path.join(results.get('data_root', ''), results['lidar_path'])
        points = read_points(path, self.load_dim, results.get('token', ''))[:, self.use_dims]
        return drop_points(results, points, self.point_cloud_range)

    def __repr__(self) -> str:
        return (f'LoadLidarPoints(load_dim={self.load_dim}, use_dims={self.use_dims}, '
                f'point_cloud_range={self.point_cloud_range})')


def read_footprint(path: str, token: str) -> list:
    if not os.path.isfile(path):
        raise SampleLoadError(f'footprint {path} of instance {token} does not exist: regenerate the world '
                              "(tools/create_data.py synthetic --world indoor) or use footprint='box'", token, path)
    with open(path) as f:
        doc = json.load(f)
    if doc.get('frame', 'global') != 'global' or not doc.get('polygons'):
        raise DataError(f"footprint {path}: expected frame 'global' and a non-empty 'polygons' list, got "
                        f"frame={doc.get('frame')!r} with {len(doc.get('polygons') or [])} polygons")
    return [np.asarray(r, np.float64).reshape(-1, 2) for r in doc['polygons']]


@TRANSFORMS.register_module()
class LoadFootprints:
    """``gt_polygons``: per instance of ``instance_tokens`` its footprint rings (K, 2) in the LiDAR frame,
    read from ``<data_root>/<footprint_dir>/<token>.json`` (global frame; cached per process)."""

    def __init__(self, footprint_dir: str = FOOTPRINT_DIR):
        self.footprint_dir = footprint_dir
        self._cache: Dict[str, list] = {}

    def _global(self, data_root: str, token: str) -> list:
        if token not in self._cache:
            self._cache[token] = read_footprint(os.path.join(data_root, self.footprint_dir, f'{token}.json'), token)
        return self._cache[token]

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        global2lidar = invert_transform(np.asarray(results['lidar2global']))
        polys = [self._global(results.get('data_root', ''), str(t)) for t in results['instance_tokens']]
        rings = [r for p in polys for r in p]
        if rings:  # one transform for all vertices of the sample
            flat = np.concatenate(rings)
            moved = transform_points(global2lidar, np.c_[flat, np.zeros(len(flat))])[:, :2]
            parts = np.split(moved, np.cumsum([len(r) for r in rings])[:-1])
        else:
            parts = []
        bounds = np.cumsum([0] + [len(p) for p in polys])
        results['gt_polygons'] = [parts[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        return results

    def __repr__(self) -> str:
        return f'LoadFootprints(footprint_dir={self.footprint_dir!r})'
