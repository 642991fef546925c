"""BEV map rasterizer: map-expansion geometry -> (N_map, H, W) uint8 masks in the ego frame.

Own shapely clipping + cv2 drawing (the devkit's ``get_map_mask`` fails under shapely 2 when
a line re-enters the patch, see docs/datasets.md).  ``divider`` draws lane and road dividers as
lines, ``ped_crossing`` fills polygons, ``boundary`` draws the contour of the union of road
segments and lanes.  Geometry per map location is loaded once per process and cached.
"""
from __future__ import annotations

import os
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

import cv2
import numpy as np
import shapely

from bevstack.constants import MAP_CLASS_LAYERS, MAP_CLASSES
from bevstack.geometry import invert_transform
from bevstack.registry import TRANSFORMS

from ..errors import DataError
from ..file_io import corrupt_json_error
from .bev_aug import bev_pixel_affine

POLYGON_LAYERS = ('drivable_area', 'road_segment', 'road_block', 'lane', 'ped_crossing',
                  'walkway', 'stop_line', 'carpark_area')
LINE_LAYERS = ('road_divider', 'lane_divider', 'traffic_light')
MAP_LAYERS = POLYGON_LAYERS + LINE_LAYERS
_SHIFT = 3  # cv2 sub-pixel bits: coordinates are drawn with 1/8-pixel precision
_LOCATION_CACHE: Dict[Tuple[str, str], 'LocationGeometry'] = {}


class LocationGeometry:
    """Shapely geometries (global frame) of the map layers of one location, with an STRtree
    per layer for patch queries."""

    def __init__(self, layers: Mapping[str, Sequence[Any]]):
        self.geoms, self.trees = {}, {}
        for name, geoms in layers.items():
            arr = np.asarray([g for g in geoms if g is not None and not g.is_empty], dtype=object)
            if name in POLYGON_LAYERS and len(arr):
                arr = shapely.make_valid(arr)  # the devkit drops invalid polygons silently
            self.geoms[name] = arr
            self.trees[name] = shapely.STRtree(arr)

    @classmethod
    def from_nusc_map(cls, nusc_map, layers: Sequence[str]) -> 'LocationGeometry':
        """Extract ``layers`` from a devkit ``NuScenesMap`` (one pass per layer)."""
        out = {}
        for name in layers:
            records = getattr(nusc_map, name)
            if name == 'drivable_area':
                out[name] = [shapely.union_all([nusc_map.extract_polygon(t)
                                                for t in r['polygon_tokens']]) for r in records]
            elif name in POLYGON_LAYERS:
                out[name] = [nusc_map.extract_polygon(r['polygon_token']) for r in records]
            else:
                out[name] = [nusc_map.extract_line(r['line_token']) for r in records]
        return cls(out)

    def query(self, layer: str, patch) -> np.ndarray:
        """Geometries of ``layer`` whose bounding box meets ``patch``."""
        if layer not in self.geoms:
            return np.empty(0, dtype=object)
        return self.geoms[layer][self.trees[layer].query(patch)]


def load_location_geometry(data_root: str, location: str, layers: Sequence[str]):
    """Cached :class:`LocationGeometry` of ``<data_root>/maps/expansion/<location>.json``."""
    key = (os.path.abspath(data_root), location)
    cached = _LOCATION_CACHE.get(key)
    if cached is not None and all(name in cached.geoms for name in layers):
        return cached
    path = os.path.join(data_root, 'maps', 'expansion', f'{location}.json')
    if not os.path.isfile(path):
        raise DataError(f'map file {path} (location {location!r}) does not exist: install the '
                        f'nuScenes map expansion into {data_root}/maps/expansion, or create a '
                        f'synthetic world with `python tools/create_data.py synthetic --out DIR`')
    from nuscenes.map_expansion.map_api import NuScenesMap
    wanted = sorted(set(layers) | set(cached.geoms if cached is not None else ()))
    try:
        nusc_map = NuScenesMap(dataroot=data_root, map_name=location)
    except ValueError as err:  # a cut map file: json.JSONDecodeError without the file's name
        bad = corrupt_json_error([path], 're-download the nuScenes map expansion (v1.3) or '
                                         'regenerate the synthetic world')
        if bad is None:
            raise
        raise bad from err
    geom = LocationGeometry.from_nusc_map(nusc_map, wanted)
    _LOCATION_CACHE[key] = geom
    return geom


def _pixel_paths(geoms: np.ndarray, affine: np.ndarray) -> list:
    """Line-like geometries -> list of (K, 2) int32 cv2 point arrays (shifted by _SHIFT bits)."""
    coords, index = shapely.get_coordinates(geoms, return_index=True)
    if not len(coords):
        return []
    pix = coords @ affine[:2, :2].T + affine[:2, 2]
    pix = np.round(pix * (1 << _SHIFT)).astype(np.int32)
    splits = np.flatnonzero(np.diff(index)) + 1
    return [p for p in np.split(pix, splits) if len(p) >= 2]


def _parts(geoms: np.ndarray, type_ids: Tuple[int, ...]) -> np.ndarray:
    parts = shapely.get_parts(geoms)
    return parts[np.isin(shapely.get_type_id(parts), type_ids)]


@TRANSFORMS.register_module()
class MapRasterizer:
    """Draw ``classes`` (default ``constants.MAP_CLASSES``) over ``bev_range`` = (x_min, y_min,
    x_max, y_max) at ``resolution`` m/cell -> ``gt_map`` (N_map, H, W) uint8 in the (augmented)
    ego frame.  ``thickness`` is cv2's: 1 -> 1 px, 2 -> 3 px, 3 -> 5 px, 5 -> 7 px wide lines
    (a few pixels, as HDMapNet/BEVerse draw them at 0.15 m)."""

    def __init__(self, bev_range: Sequence[float] = (-30.0, -15.0, 30.0, 15.0),
                 resolution: float = 0.15, classes: Sequence[str] = MAP_CLASSES,
                 class_layers: Optional[Mapping[str, Sequence[str]]] = None,
                 contour_classes: Sequence[str] = ('boundary',), thickness: int = 3):
        self.bev_range = tuple(float(v) for v in bev_range)
        self.resolution, self.thickness = float(resolution), int(thickness)
        x_min, y_min, x_max, y_max = self.bev_range
        if x_max <= x_min or y_max <= y_min or self.resolution <= 0:
            raise ValueError(f'MapRasterizer: bad bev_range {self.bev_range} or resolution '
                             f'{resolution}')
        self.shape = (int(round((x_max - x_min) / self.resolution)),
                      int(round((y_max - y_min) / self.resolution)))
        self.classes = tuple(classes)
        self.class_layers = self._check_layers(self.classes, class_layers or MAP_CLASS_LAYERS)
        self.contour_classes = tuple(contour_classes)

    @staticmethod
    def _check_layers(classes, class_layers) -> Dict[str, Tuple[str, ...]]:
        missing = [c for c in classes if c not in class_layers]
        if missing:
            raise ValueError(f'MapRasterizer: unknown map class(es) {missing}; valid classes are '
                             f'{sorted(class_layers)} (or give class_layers=dict(name=(layers)))')
        out = {c: tuple(class_layers[c]) for c in classes}
        bad = sorted({layer for layers in out.values() for layer in layers} - set(MAP_LAYERS))
        if bad:
            raise ValueError(f'MapRasterizer: unknown map layer(s) {bad}; valid layers are '
                             f'{list(MAP_LAYERS)}')
        return out

    @property
    def layers(self) -> Tuple[str, ...]:
        return tuple(sorted({layer for v in self.class_layers.values() for layer in v}))

    def _frames(self, ego2global: np.ndarray, bev_aug: np.ndarray):
        """Global->pixel 3x3 affine and the (margin-enlarged) BEV patch polygon in global."""
        g2a = np.asarray(bev_aug, dtype=np.float64) @ invert_transform(ego2global)
        g2a_2d = np.eye(3)
        g2a_2d[:2, :2], g2a_2d[:2, 2] = g2a[:2, :2], g2a[:2, 3]
        margin = (self.thickness + 2) * self.resolution
        x_min, y_min, x_max, y_max = self.bev_range
        corners = np.array([[x_min - margin, y_min - margin, 1], [x_max + margin, y_min - margin, 1],
                            [x_max + margin, y_max + margin, 1], [x_min - margin, y_max + margin, 1]])
        patch = shapely.Polygon((corners @ np.linalg.inv(g2a_2d).T)[:, :2])
        return bev_pixel_affine(self.bev_range, self.resolution) @ g2a_2d, patch

    def rasterize(self, geom: LocationGeometry, ego2global, bev_aug=None) -> np.ndarray:
        """(N_map, H, W) uint8 masks around the ego pose ``ego2global`` (4x4)."""
        bev_aug = np.eye(4) if bev_aug is None else bev_aug
        affine, patch = self._frames(np.asarray(ego2global, dtype=np.float64), bev_aug)
        masks = np.zeros((len(self.classes),) + self.shape, dtype=np.uint8)
        for i, name in enumerate(self.classes):
            layers = self.class_layers[name]
            geoms = np.concatenate([geom.query(layer, patch) for layer in layers])
            if not len(geoms):
                continue
            clipped = shapely.intersection(geoms, patch)
            if name in self.contour_classes:
                union = shapely.union_all(_parts(clipped, (3,)))
                paths = _pixel_paths(_parts(shapely.boundary(union), (1, 2)), affine)
                cv2.polylines(masks[i], paths, False, 1, self.thickness, cv2.LINE_8, _SHIFT)
            elif all(layer in LINE_LAYERS for layer in layers):
                paths = _pixel_paths(_parts(clipped, (1, 2)), affine)
                cv2.polylines(masks[i], paths, False, 1, self.thickness, cv2.LINE_8, _SHIFT)
            else:  # filled: the union's parts are disjoint, so even-odd filling of rings is exact
                union = shapely.union_all(_parts(clipped, (3,)))
                rings = shapely.get_rings(_parts(np.asarray([union], dtype=object), (3,)))
                cv2.fillPoly(masks[i], _pixel_paths(rings, affine), 1, cv2.LINE_8, _SHIFT)
        return masks

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        geom = load_location_geometry(results['data_root'], results['location'], self.layers)
        results['gt_map'] = self.rasterize(geom, results['ego2global'], results.get('bev_aug'))
        results['map_meta'] = dict(bev_range=self.bev_range, resolution=self.resolution,
                                   classes=self.classes)
        return results

    def __repr__(self) -> str:
        return (f'MapRasterizer(bev_range={self.bev_range}, resolution={self.resolution}, '
                f'classes={self.classes}, thickness={self.thickness})')
