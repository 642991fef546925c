"""Lane connectors across junctions: polygons, arcline paths (devkit shapes) and connectivity."""
from __future__ import annotations

import numpy as np

from .town import LANE_WIDTH


def _arcline(p1, h1, p2, h2) -> dict:
    """Arcline path from pose (p1, h1) to (p2, h2) for straight or 90-degree moves: an arc of the
    shorter offset plus a straight, as the devkit's LSL / RSR shapes."""
    a = np.array([np.cos(h1), np.sin(h1)])
    rel = p2 - p1
    dx, dy = float(rel @ a), float(rel @ np.array([-a[1], a[0]]))
    pose = lambda p, h: [float(p[0]), float(p[1]), float(h)]  # noqa: E731
    if abs(np.sin(h2 - h1)) < 1e-6:
        return {'start_pose': pose(p1, h1), 'end_pose': pose(p2, h2), 'shape': 'LSL', 'radius': 999.0,
                'segment_length': [0.0, max(dx, 0.0), 0.0]}
    shape = 'LSL' if dy > 0 else 'RSR'
    dy = abs(dy)
    radius = max(min(dx, dy), 0.5)
    arc = radius * np.pi / 2
    segments = [0.0, dx - dy, arc] if dx >= dy else [arc, dy - dx, 0.0]
    return {'start_pose': pose(p1, h1), 'end_pose': pose(p2, h2), 'shape': shape, 'radius': float(radius),
            'segment_length': [float(v) for v in segments]}


def _hull(points) -> list:
    """The points in counter-clockwise order around their centroid (a valid convex polygon)."""
    pts = np.asarray(points, dtype=np.float64)
    ang = np.arctan2(*(pts - pts.mean(0)).T[::-1])
    return [(float(x), float(y)) for x, y in pts[np.argsort(ang)]]


def add_lane_connectors(mb, lane_ends: dict) -> None:
    """Connect every lane arriving at a junction to the lanes leaving it straight on (same lane
    index) and to the kerb-side lane of each turn (no U-turns).

    `lane_ends[(node, 'in' | 'out', travel_dir, lane_index)] = (token, centre xy, heading, kerb)`."""
    for (node, end, travel, k), (tok_in, p_in, h_in, kerb_in) in lane_ends.items():
        if end != 'in':
            continue
        for turn in (0, 1, 3):  # straight, left, right
            out_dir = (travel + turn) % 4
            k_out = k if turn == 0 else 0
            key = (node, 'out', out_dir, k_out)
            if key not in lane_ends:
                continue
            tok_out, p_out, h_out, kerb_out = lane_ends[key]
            half_in, half_out = kerb_in * LANE_WIDTH / 2, kerb_out * LANE_WIDTH / 2
            poly = mb.polygon(_hull([p_in - half_in, p_in + half_in, p_out - half_out, p_out + half_out]))
            conn = mb.add('lane_connector', polygon_token=poly)
            mb.arcline_path_3[conn] = [_arcline(p_in, h_in, p_out, h_out)]
            mb.connectivity[conn] = {'incoming': [tok_in], 'outgoing': [tok_out]}
            mb.connectivity[tok_in]['outgoing'].append(conn)
            mb.connectivity[tok_out]['incoming'].append(conn)


def lane_end_keys(node_from, node_to, travel: int, k: int):
    """Keys of a lane's two ends in `lane_ends`: it leaves `node_from` and arrives at `node_to`."""
    return (tuple(node_from), 'out', travel, k), (tuple(node_to), 'in', travel, k)


