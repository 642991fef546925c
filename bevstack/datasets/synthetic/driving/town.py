"""A procedural grid town: roads with lanes, parking strips, sidewalks, crossings and buildings.

The town is the single source of geometry: the map-expansion json, the ground texture of the
camera renderer, the LiDAR scene and the agents' routes are all derived from it.  Coordinates
are in the global (map) frame, metres, all positive (the devkit's canvas starts at 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LANE_WIDTH = 3.5
PARK_WIDTH = 3.0
SIDEWALK_WIDTH = 3.0
CROSSING_WIDTH = 3.0
MARGIN = 60.0  # canvas border around the outermost roads

# Directions of travel on the grid: east, north, west, south.
DIRS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.float64)


@dataclass
class Town:
    """A grid of `len(xs)` vertical and `len(ys)` horizontal two-way roads."""

    location: str
    xs: np.ndarray            # (n,) x of the vertical roads
    ys: np.ndarray            # (m,) y of the horizontal roads
    lanes_v: np.ndarray       # (n,) lanes per direction of each vertical road
    lanes_h: np.ndarray       # (m,)
    park_v: np.ndarray        # (n,) parking-strip width on each side (0 = none)
    park_h: np.ndarray        # (m,)
    drive_left: bool          # Singapore drives on the left
    buildings: np.ndarray = field(default=None)  # (K, 7) boxes x, y, z, w, l, h, yaw

    @property
    def hw_v(self) -> np.ndarray:
        """Half widths of the vertical roads (kerb to kerb)."""
        return self.lanes_v * LANE_WIDTH + self.park_v

    @property
    def hw_h(self) -> np.ndarray:
        return self.lanes_h * LANE_WIDTH + self.park_h

    @property
    def canvas_edge(self) -> tuple:
        return float(self.xs[-1] + MARGIN), float(self.ys[-1] + MARGIN)

    def node_xy(self, i: int, j: int) -> np.ndarray:
        return np.array([self.xs[i], self.ys[j]], dtype=np.float64)

    def road_of_move(self, i: int, j: int, direction: int):
        """(half width, lanes per direction, parking width) of the road a move from node (i, j) uses."""
        if direction in (0, 2):
            return self.hw_h[j], self.lanes_h[j], self.park_h[j]
        return self.hw_v[i], self.lanes_v[i], self.park_v[i]

    def side_normal(self, direction: int) -> np.ndarray:
        """Unit normal pointing to the kerb side a vehicle drives on (right, or left in Singapore)."""
        dx, dy = DIRS[direction]
        right = np.array([dy, -dx])
        return -right if self.drive_left else right

    def valid_dirs(self, i: int, j: int) -> list:
        """Directions one can leave node (i, j) in without leaving the grid."""
        out = []
        for d, (dx, dy) in enumerate(DIRS.astype(int)):
            if 0 <= i + dx < len(self.xs) and 0 <= j + dy < len(self.ys):
                out.append(d)
        return out


def build_town(location: str, seed: int, n_cols: int = 5, n_rows: int = 5) -> Town:
    """Random grid town for one map location (deterministic in `seed` and `location`)."""
    from bevstack.constants import MAP_LOCATIONS
    rng = np.random.default_rng([seed, MAP_LOCATIONS.index(location), 7])
    xs = MARGIN + np.concatenate([[0.0], np.cumsum(rng.uniform(75.0, 115.0, n_cols - 1))])
    ys = MARGIN + np.concatenate([[0.0], np.cumsum(rng.uniform(75.0, 115.0, n_rows - 1))])
    town = Town(
        location=location, xs=xs, ys=ys,
        lanes_v=rng.choice([1, 2], n_cols, p=[0.55, 0.45]),
        lanes_h=rng.choice([1, 2], n_rows, p=[0.55, 0.45]),
        park_v=np.full(n_cols, PARK_WIDTH),  # every road has kerbside parking
        park_h=np.full(n_rows, PARK_WIDTH),
        drive_left=location.startswith('singapore'),
    )
    town.buildings = _place_buildings(town, rng)
    return town


def _place_buildings(town: Town, rng) -> np.ndarray:
    """One or two building blocks inside every city block, set back from the sidewalks."""
    boxes = []
    setback = SIDEWALK_WIDTH + 2.0
    for i in range(len(town.xs) - 1):
        for j in range(len(town.ys) - 1):
            x0 = town.xs[i] + town.hw_v[i] + setback
            x1 = town.xs[i + 1] - town.hw_v[i + 1] - setback
            y0 = town.ys[j] + town.hw_h[j] + setback
            y1 = town.ys[j + 1] - town.hw_h[j + 1] - setback
            if rng.random() < 0.5:  # split the block in two along its longer side
                if x1 - x0 > y1 - y0:
                    xm = 0.5 * (x0 + x1)
                    parts = [(x0, xm - 3, y0, y1), (xm + 3, x1, y0, y1)]
                else:
                    ym = 0.5 * (y0 + y1)
                    parts = [(x0, x1, y0, ym - 3), (x0, x1, ym + 3, y1)]
            else:
                parts = [(x0, x1, y0, y1)]
            for a0, a1, b0, b1 in parts:
                height = rng.uniform(6.0, 30.0)
                boxes.append([(a0 + a1) / 2, (b0 + b1) / 2, height / 2, b1 - b0, a1 - a0, height, 0.0])
    for i in range(len(town.xs) - 1):  # a row of buildings outside the outermost roads
        x0 = town.xs[i] + town.hw_v[i] + setback
        x1 = town.xs[i + 1] - town.hw_v[i + 1] - setback
        for y_edge, sgn, hw in ((town.ys[0], -1, town.hw_h[0]), (town.ys[-1], 1, town.hw_h[-1])):
            depth, height = rng.uniform(12.0, 25.0), rng.uniform(6.0, 30.0)
            yc = y_edge + sgn * (hw + setback + depth / 2)
            boxes.append([(x0 + x1) / 2, yc, height / 2, depth, x1 - x0, height, 0.0])
    for j in range(len(town.ys) - 1):
        y0 = town.ys[j] + town.hw_h[j] + setback
        y1 = town.ys[j + 1] - town.hw_h[j + 1] - setback
        for x_edge, sgn, hw in ((town.xs[0], -1, town.hw_v[0]), (town.xs[-1], 1, town.hw_v[-1])):
            depth, height = rng.uniform(12.0, 25.0), rng.uniform(6.0, 30.0)
            xc = x_edge + sgn * (hw + setback + depth / 2)
            boxes.append([xc, (y0 + y1) / 2, height / 2, y1 - y0, depth, height, 0.0])
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 7)


def random_route(town: Town, rng, start: tuple, direction: int, n_moves: int,
                 p_straight: float = 0.5) -> tuple:
    """A random walk on the grid: returns (nodes (k+1, 2) int, dirs (k,) int)."""
    i, j = start
    if direction not in town.valid_dirs(i, j):
        direction = rng.choice(town.valid_dirs(i, j))
    nodes, dirs = [(i, j)], []
    for _ in range(n_moves):
        dirs.append(direction)
        i, j = i + int(DIRS[direction][0]), j + int(DIRS[direction][1])
        nodes.append((i, j))
        options = town.valid_dirs(i, j)
        straight, left, right = direction, (direction + 1) % 4, (direction + 3) % 4
        weights = {straight: p_straight, left: (1 - p_straight) / 2, right: (1 - p_straight) / 2}
        choices = [d for d in options if d in weights]
        probs = np.array([weights[d] for d in choices])
        direction = int(rng.choice(choices, p=probs / probs.sum()))
    return np.asarray(nodes, dtype=np.int64), np.asarray(dirs, dtype=np.int64)
