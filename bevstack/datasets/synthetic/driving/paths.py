"""Grid routes -> smooth polylines (straights + circular fillets) and padded path arrays.

A path is a polyline with the tangent heading at each vertex and its cumulative arc length.
Paths of many agents are padded into (A, P) arrays so positions at arc lengths are looked up
for all agents at once (`lookup`).
"""
from __future__ import annotations

import numpy as np

from .town import CROSSING_WIDTH, DIRS, LANE_WIDTH, SIDEWALK_WIDTH, Town


def lateral_offset(town: Town, i: int, j: int, direction: int, kind: str, lane: int) -> float:
    """Distance from the road centre line to the agent's line on the road a move uses."""
    hw, lanes, park = town.road_of_move(i, j, direction)
    if kind == 'lane':
        return (min(lane, lanes - 1) + 0.5) * LANE_WIDTH
    if kind == 'bike':  # outer edge of the outer lane
        return lanes * LANE_WIDTH - 0.8
    if kind == 'sidewalk':
        return hw + SIDEWALK_WIDTH / 2
    raise ValueError(f'unknown path kind {kind!r}; expected lane, bike or sidewalk')


def _arc(center, radius, p_from, p_to, n=9):
    a0 = np.arctan2(*(p_from - center)[::-1])
    a1 = np.arctan2(*(p_to - center)[::-1])
    delta = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
    ang = a0 + delta * np.linspace(0, 1, n)
    pts = center + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return pts, ang + np.sign(delta) * np.pi / 2  # points and tangent headings


def route_polyline(town: Town, nodes: np.ndarray, dirs: np.ndarray, kind: str, lane: int = 0,
                   jitter: float = 0.0):
    """Polyline (P, 2), headings (P,), arc length (P,), and per interior node the arc length at
    which the agent reaches the node's approach (stop) point and its turn span.

    Returns (xy, heading, s, approach_s (k-1,), turn_span (k-1, 2) with NaN for straight)."""
    pts, heads, approach_xy, turns = [], [], [], []
    offs = [lateral_offset(town, *nodes[m], dirs[m], kind, lane) + jitter for m in range(len(dirs))]
    normals = [town.side_normal(d) for d in dirs]
    pts.append([town.node_xy(*nodes[0]) + offs[0] * normals[0]])
    heads.append([_dir_heading(dirs[0])])
    for m in range(1, len(dirs)):
        node = town.node_xy(*nodes[m])
        a, b = DIRS[dirs[m - 1]], DIRS[dirs[m]]
        n_in, n_out = normals[m - 1], normals[m]
        # half width of the road being crossed when arriving at the node
        hw_cross = town.hw_h[nodes[m][1]] if dirs[m - 1] in (1, 3) else town.hw_v[nodes[m][0]]
        approach = node + offs[m - 1] * n_in - a * (hw_cross + CROSSING_WIDTH + 1.0)
        approach_xy.append(approach)
        if dirs[m] == dirs[m - 1]:
            pts.append([node + offs[m - 1] * n_in])
            heads.append([_dir_heading(dirs[m])])
            turns.append(None)
            continue
        corner = node + offs[m - 1] * n_in + offs[m] * n_out
        hw_in = town.road_of_move(*nodes[m - 1], dirs[m - 1])[0]
        c_a, c_b = offs[m] * float(n_out @ a), offs[m - 1] * float(n_in @ b)
        radius = max(1.5, min(c_a + hw_cross, hw_in - c_b))  # arc starts/ends at the junction box
        t1, t2 = corner - a * radius, corner + b * radius
        arc, arc_heads = _arc(t1 + b * radius, radius, t1, t2)
        pts.append(arc)
        heads.append(arc_heads)
        turns.append((t1, t2))
    pts.append([town.node_xy(*nodes[-1]) + offs[-1] * normals[-1]])
    heads.append([_dir_heading(dirs[-1])])
    xy = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pts])
    heading = np.concatenate([np.asarray(h, dtype=np.float64).ravel() for h in heads])
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    xy, heading = xy[keep], np.unwrap(heading[keep])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    approach_s = np.array([_closest_s(xy, s, p) for p in approach_xy]) if approach_xy else np.zeros(0)
    span = np.full((len(turns), 2), np.nan)
    for k, t in enumerate(turns):
        if t is not None:
            span[k] = [_closest_s(xy, s, t[0]), _closest_s(xy, s, t[1])]
    return xy, heading, s, approach_s, span


def _dir_heading(direction: int) -> float:
    return float(np.arctan2(DIRS[direction][1], DIRS[direction][0]))


def _closest_s(xy: np.ndarray, s: np.ndarray, p: np.ndarray) -> float:
    """Arc length of the point of the polyline closest to p."""
    a, b = xy[:-1], xy[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    dist = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
    k = int(np.argmin(dist))
    return float(s[k] + t[k] * (s[k + 1] - s[k]))


class PathBank:
    """Paths of many agents padded to (A, P) for vectorised arc-length lookups."""

    def __init__(self, paths: list):
        n_pts = max(len(p[0]) for p in paths)
        n = len(paths)
        self.xy = np.zeros((n, n_pts, 2))
        self.heading = np.zeros((n, n_pts))
        self.s = np.zeros((n, n_pts))
        self.length = np.zeros(n)
        for a, (xy, head, s) in enumerate(paths):
            k = len(xy)
            self.xy[a, :k], self.xy[a, k:] = xy, xy[-1]
            self.heading[a, :k], self.heading[a, k:] = head, head[-1]
            self.s[a, :k] = s
            self.s[a, k:] = s[-1] + 1e-6 * np.arange(1, n_pts - k + 1)
            self.length[a] = s[-1]
        self._offset = (self.s[:, -1].max() + 10.0) * np.arange(n)[:, None]
        self._flat = (self.s + self._offset).ravel()

    def lookup(self, agent: np.ndarray, s_query: np.ndarray):
        """Positions (N, 2) and headings (N,) of agents `agent` (N,) at arc lengths (N,)."""
        n_pts = self.s.shape[1]
        s_q = np.clip(s_query, 0.0, self.length[agent])
        idx = np.searchsorted(self._flat, s_q + self._offset[agent, 0], side='right') - 1
        k = np.clip(idx - agent * n_pts, 0, n_pts - 2)
        s0, s1 = self.s[agent, k], self.s[agent, k + 1]
        w = np.clip((s_q - s0) / np.maximum(s1 - s0, 1e-9), 0.0, 1.0)
        xy = self.xy[agent, k] * (1 - w)[:, None] + self.xy[agent, k + 1] * w[:, None]
        head = self.heading[agent, k] * (1 - w) + self.heading[agent, k + 1] * w
        return xy, head
