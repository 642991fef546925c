"""Rasterise per-instance BEV footprints (polygons or rotated boxes) to (G, H, W) masks on the model's grid.

A cell is inside when its centre is (nonzero winding rule, so the rings of one instance form their union).
All rings of a sample are filled at once by a scanline fill: every (edge, row) crossing is generated with
numpy, its winding sign added at the first cell right of the crossing, and a cumulative sum along the row
gives the winding number of every cell; no loop over instances or cells.
Raster convention of the project (AxisFusionPCCN): row i along +x from x_min, column j along +y from y_min.
"""
from __future__ import annotations

from typing import Any, Dict, Sequence

import numpy as np

from bevstack.geometry import box_corners
from bevstack.registry import TRANSFORMS

from ..errors import DataError

FOOTPRINT_MODES = ('polygon', 'box')


def bev_grid(point_cloud_range: Sequence[float], voxel_size: Sequence[float]):
    """(x_min, y_min), (dx, dy) and the (H, W) cell counts of a range and cell size."""
    x0, y0, x1, y1 = (float(point_cloud_range[i]) for i in (0, 1, 3, 4))
    dx, dy = float(voxel_size[0]), float(voxel_size[1])
    return (x0, y0), (dx, dy), (int(round((x1 - x0) / dx)), int(round((y1 - y0) / dy)))


def supersample_factor(value, owner: str) -> int:
    """``supersample`` checked (a whole number >= 1; 1: cell centres) for ``owner``'s error message."""
    if int(value) != value or value < 1:
        raise ValueError(f'{owner} supersample={value!r}: a whole number >= 1 (1: cell centres), the same for '
                         'RasterizeFootprints and BEVMaskMetric (footprint_supersample in the IndoorBEV configs)')
    return int(value)


def rasterize_rings(rings: Sequence[np.ndarray], owner: Sequence[int], n: int, point_cloud_range,
                    voxel_size, supersample: int = 1) -> np.ndarray:
    """Rings (K_r, 2) of (x, y) vertices, each owned by one of n instances -> (n, H, W) bool masks.
    ``supersample`` s > 1: a cell is inside when any of its s x s sub-cell centres is, so a part thinner than a
    cell (a 4 cm door leaf under 5 cm cells) stays one connected line instead of breaking into dashes."""
    if supersample > 1:
        sub = rasterize_rings(rings, owner, n, point_cloud_range,
                              (voxel_size[0] / supersample, voxel_size[1] / supersample))
        s = supersample  # OR over the s x s sub-cells as s + s strided slices (a reduce over two axes of a 5-d view
        # took half of this function's time)
        rows = np.logical_or.reduce([sub[:, i::s] for i in range(s)])
        return np.logical_or.reduce([rows[:, :, j::s] for j in range(s)])
    (x0, y0), (dx, dy), (h, w) = bev_grid(point_cloud_range, voxel_size)
    masks = np.zeros((n, h, w), bool)
    rings = [np.asarray(r, np.float64).reshape(-1, 2) for r in rings]
    if not rings or n == 0:
        return masks
    start = np.concatenate([r for r in rings])
    end = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
    inst = np.repeat(np.asarray(owner, np.int64), [len(r) for r in rings])
    # continuous row coordinate whose integers are cell centres; rows r with lo <= r < hi are crossed
    ra, rb = (start[:, 0] - x0) / dx - 0.5, (end[:, 0] - x0) / dx - 0.5
    lo = np.clip(np.ceil(np.minimum(ra, rb)), 0, h).astype(np.int64)
    hi = np.clip(np.ceil(np.maximum(ra, rb)), 0, h).astype(np.int64)
    count = hi - lo
    edge = np.repeat(np.arange(len(start)), count)
    if not len(edge):
        return masks
    row = lo[edge] + np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count)
    t = (row - ra[edge]) / (rb[edge] - ra[edge])
    y_cross = start[edge, 1] + t * (end[edge, 1] - start[edge, 1])
    col = np.clip(np.ceil((y_cross - y0) / dy - 0.5), 0, w).astype(np.int64)  # first cell centre at/after it
    # int16: an instance's winding number is bounded by its rings' crossings of one row, far below 2^15
    winding = np.zeros((n, h, w + 1), np.int16)
    np.add.at(winding, (inst[edge], row, col), np.where(rb[edge] > ra[edge], 1, -1).astype(np.int16))
    return np.cumsum(winding, axis=2, dtype=np.int16)[:, :, :w] != 0


def box_rings(boxes: np.ndarray) -> list:
    """(G, >= 7) boxes -> G rings (4, 2): the rotated rectangles of their ground footprints."""
    boxes = np.asarray(boxes, np.float64)
    return list(box_corners(boxes)[:, :4, :2]) if len(boxes) else []


@TRANSFORMS.register_module()
class RasterizeFootprints:
    """``gt_polygons`` (G lists of rings, ``footprint='polygon'``) or the rotated ``gt_boxes``
    (``footprint='box'``, the seed's real labels) -> ``gt_masks`` (G, H, W) bool on the grid of
    ``point_cloud_range`` / ``voxel_size``. Put it last: it reads the augmented geometry. Instances whose
    footprint covers no cell centre (cropped to nothing) are dropped and counted in
    ``results['footprints_dropped']``."""

    def __init__(self, point_cloud_range: Sequence[float], voxel_size: Sequence[float],
                 footprint: str = 'polygon', supersample: int = 1):
        if footprint not in FOOTPRINT_MODES:
            raise ValueError(f'RasterizeFootprints footprint={footprint!r}: valid values are {FOOTPRINT_MODES}')
        self.point_cloud_range, self.voxel_size, self.footprint = tuple(point_cloud_range), tuple(voxel_size), footprint
        self.supersample = supersample_factor(supersample, 'RasterizeFootprints')

    def _rings(self, results: Dict[str, Any]):
        if self.footprint == 'box':
            rings = box_rings(results['gt_boxes'])
            return rings, list(range(len(rings)))
        if 'gt_polygons' not in results:
            raise DataError(f"RasterizeFootprints(footprint='polygon'): sample {results.get('token')} has no "
                            "'gt_polygons'; put LoadFootprints before it or use footprint='box'")
        polys = results['gt_polygons']
        return [r for p in polys for r in p], [i for i, p in enumerate(polys) for _ in p]

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        rings, owner = self._rings(results)
        n = len(results['gt_labels'])
        masks = rasterize_rings(rings, owner, n, self.point_cloud_range, self.voxel_size, self.supersample)
        keep = masks.any(axis=(1, 2))
        results['footprints_dropped'] = results.get('footprints_dropped', 0) + int((~keep).sum())
        results['gt_masks'] = masks[keep]
        select_instances(results, keep)
        return results

    def __repr__(self) -> str:
        return (f'RasterizeFootprints(point_cloud_range={self.point_cloud_range}, voxel_size={self.voxel_size}, '
                f'footprint={self.footprint!r}, supersample={self.supersample})')


INSTANCE_KEYS = ('gt_boxes', 'gt_labels', 'instance_tokens')


def select_instances(results: Dict[str, Any], keep: np.ndarray) -> None:
    """Keep the instances where ``keep`` (G,) is true in every per-instance key (polygons included)."""
    keep = np.asarray(keep, bool)
    for key in INSTANCE_KEYS:
        if key in results:
            results[key] = np.asarray(results[key])[keep]
    if 'gt_polygons' in results:
        results['gt_polygons'] = [p for p, k in zip(results['gt_polygons'], keep) if k]
