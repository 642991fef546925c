"""Ground label raster of a town (road, parking, sidewalk, markings) used by camera and LiDAR.

Every element of the grid town is an axis-aligned rectangle, so the raster is painted with
array slices; its labels are the semantic ids of docs/synthetic_world.md.
"""
from __future__ import annotations

import numpy as np

from .town import CROSSING_WIDTH, DIRS, LANE_WIDTH, SIDEWALK_WIDTH, Town

RES = 0.1  # m per texel
# semantic ids of the ground (objects use 10 + detection class index, buildings 20, sky 0)
GRASS, ROAD, PARKING, SIDEWALK, LANE_MARK, ROAD_DIVIDER, CROSSING, STOP_LINE = 1, 2, 3, 4, 5, 6, 7, 8
GROUND_COLOR = np.zeros((9, 3))
GROUND_COLOR[[GRASS, ROAD, PARKING, SIDEWALK, LANE_MARK, ROAD_DIVIDER, CROSSING, STOP_LINE]] = [
    [78, 118, 62], [68, 68, 72], [88, 86, 90], [168, 162, 150], [232, 232, 228], [225, 190, 40],
    [236, 236, 236], [240, 240, 240]]
GROUND_INTENSITY = np.array([0, 5, 12, 14, 30, 90, 80, 90, 95], dtype=np.float64)


class GroundRaster:
    """Label raster over the town canvas with (x, y) -> label lookups."""

    def __init__(self, town: Town):
        width, height = town.canvas_edge
        self.shape = (int(np.ceil(width / RES)) + 1, int(np.ceil(height / RES)) + 1)  # [ix, iy]
        self.labels = np.full(self.shape, GRASS, dtype=np.uint8)
        self._paint(town)

    def _box(self, x0, x1, y0, y1, label, mask=None):
        i0, i1 = int(round(min(x0, x1) / RES)), int(round(max(x0, x1) / RES))
        j0, j1 = int(round(min(y0, y1) / RES)), int(round(max(y0, y1) / RES))
        view = self.labels[max(i0, 0):max(i1, i0 + 1), max(j0, 0):max(j1, j0 + 1)]
        if mask is None:
            view[...] = label
        else:
            full = np.zeros(view.shape, dtype=bool)
            a, b = min(view.shape[0], mask.shape[0]), min(view.shape[1], mask.shape[1])
            full[:a, :b] = mask[:a, :b]
            view[full] = label

    def _paint(self, town: Town):
        x_lo, x_hi = town.xs[0] - town.hw_v[0], town.xs[-1] + town.hw_v[-1]
        y_lo, y_hi = town.ys[0] - town.hw_h[0], town.ys[-1] + town.hw_h[-1]
        sw = SIDEWALK_WIDTH
        for x, hw in zip(town.xs, town.hw_v):  # sidewalks first, roads painted over them
            self._box(x - hw - sw, x + hw + sw, y_lo - sw, y_hi + sw, SIDEWALK)
        for y, hw in zip(town.ys, town.hw_h):
            self._box(x_lo - sw, x_hi + sw, y - hw - sw, y + hw + sw, SIDEWALK)
        for x, hw, lanes in zip(town.xs, town.hw_v, town.lanes_v):
            self._road(axis=0, c=x, hw=hw, lanes=lanes, lo=y_lo, hi=y_hi)
        for y, hw, lanes in zip(town.ys, town.hw_h, town.lanes_h):
            self._road(axis=1, c=y, hw=hw, lanes=lanes, lo=x_lo, hi=x_hi)
        for i, x in enumerate(town.xs):  # junction boxes, crossings and stop lines
            for j, y in enumerate(town.ys):
                hv, hh = town.hw_v[i], town.hw_h[j]
                self._box(x - hv, x + hv, y - hh, y + hh, ROAD)
                for sgn in (-1, 1):
                    self._crossing(x + sgn * hv, x + sgn * (hv + CROSSING_WIDTH), y - hh, y + hh, along_x=True)
                    self._crossing(x - hv, x + hv, y + sgn * hh, y + sgn * (hh + CROSSING_WIDTH), along_x=False)
                self._stop_lines(town, i, j)

    def _road(self, axis, c, hw, lanes, lo, hi):
        """A straight road along y (axis=0, centre x=c) or x (axis=1, centre y=c)."""
        def box(a0, a1, l0, l1, label, mask=None):
            if axis == 0:
                self._box(c + a0, c + a1, l0, l1, label, mask)
            else:
                self._box(l0, l1, c + a0, c + a1, label, None if mask is None else mask.T)
        box(-hw, hw, lo, hi, PARKING)
        box(-lanes * LANE_WIDTH, lanes * LANE_WIDTH, lo, hi, ROAD)
        box(-0.25, -0.1, lo, hi, ROAD_DIVIDER)  # double yellow centre line
        box(0.1, 0.25, lo, hi, ROAD_DIVIDER)
        n_along = int(round((hi - lo) / RES)) + 1
        dashes = ((np.arange(n_along) * RES) % 6.0) < 3.0  # 3 m dash, 3 m gap
        for k in range(1, lanes):
            for sgn in (-1, 1):
                off = sgn * k * LANE_WIDTH
                mask = np.broadcast_to(dashes[None, :], (2, n_along)) if axis == 0 else \
                    np.broadcast_to(dashes[:, None], (n_along, 2)).T
                box(off - 0.08, off + 0.08, lo, hi, LANE_MARK, mask)
        for sgn in (-1, 1):  # solid edge line between lanes and parking strip
            off = sgn * lanes * LANE_WIDTH
            box(off - 0.07, off + 0.07, lo, hi, LANE_MARK)

    def _stop_lines(self, town: Town, i: int, j: int):
        """A 0.5 m stop line across the incoming lanes of every arm, just before its crossing."""
        node = town.node_xy(i, j)
        for arm in range(4):
            a = DIRS[arm]
            if not (0 <= i + int(a[0]) < len(town.xs) and 0 <= j + int(a[1]) < len(town.ys)):
                continue
            incoming = (arm + 2) % 4
            _, lanes, _ = town.road_of_move(i, j, arm)
            h_cross = town.hw_v[i] if arm in (0, 2) else town.hw_h[j]
            n = town.side_normal(incoming)
            p0 = node + a * (h_cross + CROSSING_WIDTH)
            p1 = node + a * (h_cross + CROSSING_WIDTH + 0.5) + n * lanes * LANE_WIDTH
            self._box(p0[0], p1[0], p0[1], p1[1], STOP_LINE)

    def _crossing(self, x0, x1, y0, y1, along_x: bool):
        """Zebra stripes (0.5 m on, 0.5 m off) across the road between the given bounds."""
        ni = int(round(abs(x1 - x0) / RES))
        nj = int(round(abs(y1 - y0) / RES))
        if along_x:  # pedestrians walk along x: stripes are lines of constant y
            mask = np.broadcast_to(((np.arange(nj) * RES) % 1.0 < 0.5)[None, :], (ni, nj))
        else:
            mask = np.broadcast_to(((np.arange(ni) * RES) % 1.0 < 0.5)[:, None], (ni, nj))
        self._box(x0, x1, y0, y1, ROAD)
        self._box(x0, x1, y0, y1, CROSSING, mask)

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Labels at global (x, y); grass outside the canvas."""
        ix = np.floor(x / RES).astype(np.int64)
        iy = np.floor(y / RES).astype(np.int64)
        inside = (ix >= 0) & (iy >= 0) & (ix < self.shape[0]) & (iy < self.shape[1])
        out = np.full(x.shape, GRASS, dtype=np.uint8)
        out[inside] = self.labels[ix[inside], iy[inside]]
        return out
