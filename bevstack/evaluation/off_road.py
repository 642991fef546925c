"""Off-road rate of forecasts: the share of modes that leave the drivable area.

As the devkit's ``OffRoadRate`` (nuscenes/eval/prediction/metrics.py, nuscenes-devkit 1.2.0):
each mode's unique points (first occurrence order) are fitted with a cubic smoothing spline
(``splprep(k=3, s=0.1)``, 200 points; <= 3 unique points are used as they are), indexed at
10 px/m as ``int(y * 10), int(x * 10)`` into the location's whole-map drivable-area mask, and a
mode is off road if any point falls outside the mask or on a 0 pixel.  The mask is the devkit's
``get_map_mask(None, 0, ['drivable_area'])`` -- same shapely clipping, rounding and cv2 fill
order -- drawn only over the window the points need, not over the whole (GB-sized) map.
"""
from __future__ import annotations

import os.path as osp
import warnings
from typing import Dict, List, Tuple

import cv2
import numpy as np
from shapely import affinity
from shapely.geometry import Polygon, box

from . import json_io

PIXELS_PER_METER = 10
N_POINTS = 200
TILE = 256  # pixels per side of a drawn mask tile
# (width, height) in metres of each map, hard-coded in the devkit's MapExplorer.get_map_mask.
MAP_DIMS = {'singapore-onenorth': (1585.6, 2025.0), 'singapore-hollandvillage': (2808.3, 2922.9),
            'singapore-queenstown': (3228.6, 3687.1), 'boston-seaport': (2979.5, 2118.1)}


def _int_coords(ring) -> np.ndarray:
    return np.array(ring.coords).round().astype(np.int32)


class DrivableAreaMask:
    """The devkit's whole-map drivable-area mask of one location, drawn window by window."""

    def __init__(self, polygons: List[Polygon], location: str):
        if location not in MAP_DIMS:
            raise ValueError(f'off-road rate: map location {location!r} is not one of the devkit '
                             f'maps {sorted(MAP_DIMS)}')
        w, h = MAP_DIMS[location]
        cx, cy = w / 2, h / 2
        self.shape = tuple(int(v) for v in np.round(np.array((h, w)) * PIXELS_PER_METER))
        sy, sx = self.shape[0] / h, self.shape[1] / w
        patch = affinity.rotate(box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), 0, origin=(cx, cy))
        local = box(-w / 2, -h / 2, w / 2, h / 2)
        self.fills: List[Tuple[list, list]] = []  # (exteriors, interiors) in the devkit's order
        for poly in polygons:
            g = poly.intersection(patch)
            if g.is_empty:
                continue
            g = affinity.affine_transform(affinity.rotate(g, -0, origin=(cx, cy)), [1, 0, 0, 1, -cx, -cy])
            g = g.intersection(local)
            if g.is_empty:
                continue
            g = affinity.scale(affinity.affine_transform(g, [1.0, 0.0, 0.0, 1.0, w / 2, h / 2]),
                               xfact=sx, yfact=sy, origin=(0, 0))
            parts = [g] if g.geom_type == 'Polygon' else list(g.geoms)
            self.fills.append(([_int_coords(p.exterior) for p in parts],
                               [_int_coords(r) for p in parts for r in p.interiors]))
        self.bounds = np.array([[*np.min(np.concatenate(e), 0), *np.max(np.concatenate(e), 0)]
                                for e, _ in self.fills], dtype=np.int64).reshape(-1, 4)

    def window(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """mask[r0:r1, c0:c1] of the whole-map mask (uint8 0/1)."""
        out = np.zeros((r1 - r0, c1 - c0), np.uint8)
        hit = np.flatnonzero((self.bounds[:, 0] <= c1) & (self.bounds[:, 2] >= c0 - 1) &
                             (self.bounds[:, 1] <= r1) & (self.bounds[:, 3] >= r0 - 1))
        shift = np.array([c0, r0], np.int32)
        for i in hit:  # in drawing order: a later polygon's holes clear earlier fills
            ext, holes = self.fills[i]
            cv2.fillPoly(out, [e - shift for e in ext], 1)
            if holes:
                cv2.fillPoly(out, [r - shift for r in holes], 0)
        return out

    def on_road(self, xy: np.ndarray) -> np.ndarray:
        """(P, 2) global points -> (P,) bool: inside the mask and on a drivable pixel.  The mask is
        drawn in TILE x TILE pixel tiles, only those the points fall in."""
        rows = (xy[:, 1] * PIXELS_PER_METER).astype(int)
        cols = (xy[:, 0] * PIXELS_PER_METER).astype(int)
        inside = (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])
        out = np.zeros(len(xy), bool)
        r, c = rows[inside], cols[inside]
        tiles, inverse = np.unique(np.stack([r // TILE, c // TILE], 1), axis=0, return_inverse=True)
        hit = np.zeros(len(r), bool)
        order = np.argsort(inverse.reshape(-1), kind='stable')
        groups = np.split(order, np.cumsum(np.bincount(inverse.reshape(-1), minlength=len(tiles)))[:-1])
        for (tr, tc), sel in zip(tiles, groups):  # one cv2 drawing per tile touched
            win = self.window(tr * TILE, (tr + 1) * TILE, tc * TILE, (tc + 1) * TILE)
            hit[sel] = win[r[sel] - tr * TILE, c[sel] - tc * TILE] > 0
        out[inside] = hit
        return out


def load_drivable_polygons(data_root: str, location: str) -> List[Polygon]:
    """Drivable-area polygons of ``maps/expansion/<location>.json`` as the devkit extracts them
    (records in order, each record's polygon_tokens in order, non-empty holes)."""
    path = osp.join(data_root, 'maps', 'expansion', f'{location}.json')
    if not osp.isfile(path):
        raise FileNotFoundError(f'off-road rate: map file {path} (location {location!r}) does not '
                                'exist; install the nuScenes map expansion there (or MotionMetric(off_road=False))')
    data = json_io.load_json(path)
    nodes = {n['token']: (n['x'], n['y']) for n in data['node']}
    polys = {p['token']: p for p in data['polygon']}

    def ring(tokens):
        return [nodes[t] for t in tokens]
    out = []
    for rec in data['drivable_area']:
        for tok in rec['polygon_tokens']:
            p = polys[tok]
            holes = [ring(h['node_tokens']) for h in p['holes'] if len(h['node_tokens'])]
            out.append(Polygon(ring(p['exterior_node_tokens']), holes))
    return out


def interpolate_mode(mode: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """(T, 2) -> (n, 2) spline points, or the <= 3 unique points (the devkit's interpolate_path)."""
    from scipy import interpolate
    pts = np.atleast_2d(np.array(list(dict.fromkeys(map(tuple, mode.tolist())))))
    if len(pts) <= 3:
        return pts
    knots, _ = interpolate.splprep([pts[:, 0], pts[:, 1]], k=3, s=0.1)
    return np.stack(interpolate.splev(np.linspace(0, 1, n), knots), axis=1)


class OffRoad:
    """Per-location masks loaded on first use from ``<map_root>/maps/expansion``."""

    def __init__(self, map_root: str):
        self.map_root = map_root
        self._masks: Dict[str, DrivableAreaMask] = {}

    def mask(self, location: str) -> DrivableAreaMask:
        if location not in self._masks:
            self._masks[location] = DrivableAreaMask(load_drivable_polygons(self.map_root, location),
                                                     location)
        return self._masks[location]

    def available(self, locations) -> bool:
        """Whether every location's map file exists (else the rate is left out, with a warning)."""
        missing = sorted(loc for loc in set(locations) if not osp.isfile(
            osp.join(self.map_root, 'maps', 'expansion', f'{loc}.json')))
        if missing:
            warnings.warn(f'off-road rate left out: no map file {self.map_root}/maps/expansion/'
                          f'{missing[0]}.json (locations without one: {missing})')
        return not missing

    def modes_off_road(self, trajs: np.ndarray, location: str) -> np.ndarray:
        """(A, M, T, 2) global forecasts of one location -> (A, M) bool: mode leaves the road.

        FITPACK fits one curve per call, so the spline is a loop over modes (the devkit's own)."""
        a, m = trajs.shape[:2]
        curves = [interpolate_mode(mode) for mode in trajs.reshape(a * m, *trajs.shape[2:])]
        if not curves:
            return np.zeros((a, m), bool)
        sizes = np.array([len(c) for c in curves])
        on = self.mask(location).on_road(np.concatenate(curves))
        off = np.add.reduceat(~on, np.r_[0, np.cumsum(sizes)[:-1]]) > 0
        return off.reshape(a, m)
