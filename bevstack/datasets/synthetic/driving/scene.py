"""Populate one scene: the ego's drive, static objects along it and road users around it."""
from __future__ import annotations

import numpy as np

from bevstack.constants import DETECTION_CLASSES

from . import classes as C
from .agents import Tracks, _mover, simulate
from .paths import PathBank
from .town import CROSSING_WIDTH, DIRS, LANE_WIDTH, PARK_WIDTH, SIDEWALK_WIDTH, Town

SMALL = {'pedestrian', 'motorcycle', 'bicycle', 'traffic_cone', 'barrier'}
GROUP = {'traffic_cone': (3, 6, 2.0), 'barrier': (2, 5, 2.7)}  # min, max, spacing (m)


def _edge_frame(town: Town, node, direction: int):
    """Start point, unit direction, kerb-side normal and usable along-range of a grid edge."""
    i, j = int(node[0]), int(node[1])
    a = DIRS[direction]
    i2, j2 = i + int(a[0]), j + int(a[1])
    p0, p1 = town.node_xy(i, j), town.node_xy(i2, j2)
    if direction in (0, 2):
        h0, h1 = town.hw_v[i], town.hw_v[i2]
    else:
        h0, h1 = town.hw_h[j], town.hw_h[j2]
    lo, hi = h0 + CROSSING_WIDTH + 3.0, np.linalg.norm(p1 - p0) - h1 - CROSSING_WIDTH - 3.0
    return p0, a, town.side_normal(direction), lo, hi


def _static_pose(town: Town, node, direction, along, side, name, zone, rng):
    """Global (x, y, yaw) of a parked/static object beside the edge at `along` metres."""
    p0, a, normal, _, _ = _edge_frame(town, node, direction)
    hw, lanes, park = town.road_of_move(int(node[0]), int(node[1]), direction)
    if zone == 'sidewalk':
        lateral = hw + (0.6 if name in C.CYCLES else SIDEWALK_WIDTH / 2 + rng.uniform(-0.7, 0.7))
    elif name == 'traffic_cone':
        lateral = lanes * LANE_WIDTH + 0.5
    elif name == 'barrier':
        lateral = hw - 0.4
    else:
        lateral = lanes * LANE_WIDTH + min(PARK_WIDTH, park) / 2 + rng.uniform(-0.15, 0.15)
    xy = p0 + a * along + side * normal * lateral
    heading = np.arctan2(a[1], a[0]) + (np.pi if rng.random() < 0.5 else 0.0)
    if name == 'barrier':
        heading = np.arctan2(a[1], a[0]) + np.pi / 2  # long side along the road
    elif name == 'pedestrian':
        heading = rng.uniform(-np.pi, np.pi)
    return xy[0], xy[1], heading + rng.normal(0, 0.03)


def _place_showcase(town, rng, names, ego_edge0, ego_along0):
    """The first object of each class, in the parking strips beside the ego's start: small classes
    on its kerb, vehicles on the far kerb, packed alternately ahead of and behind the ego, so every
    class is in sensor and evaluation range in every scene.  Returns poses, classes, taken keys."""
    node, d = ego_edge0
    _, _, _, lo, hi = _edge_frame(town, node, d)
    small_side = 1.0  # the ego's own kerb; vehicles on the far kerb, a bit away from the ego
    cursors = {-1.0: (ego_along0 + 8.0, ego_along0 - 8.0)}
    poses, cls, taken = [], [], []
    unique = list(dict.fromkeys(names))
    for name in [n for n in unique if n in SMALL] + [n for n in unique if n not in SMALL]:
        size = C.CLASS_SIZE[C.class_index(name)]
        length = size[0] if name == 'barrier' else size[1]
        preferred = small_side if name in SMALL else -small_side
        for side in (preferred, -preferred):  # the other kerb when this one is full
            ahead, behind = cursors.get(side, (ego_along0 + 4.0, ego_along0 - 4.0))
            fits_ahead, fits_behind = ahead + length <= hi, behind - length >= lo
            if fits_ahead or fits_behind:
                break
        else:
            continue  # no room on this edge: the class is placed at random below
        go_ahead = fits_ahead and (len(cls) % 2 == 0 or not fits_behind)
        centre = ahead + length / 2 if go_ahead else behind - length / 2
        gap = rng.uniform(1.0, 3.0)
        cursors[side] = (ahead + length + gap, behind) if go_ahead else (ahead, behind - length - gap)
        poses.append(_static_pose(town, node, d, centre, side, name, 'park', rng))
        cls.append(C.class_index(name))
        taken.append(_kerb_key(town, node, d, side, 'park', centre, length))
    for side, (ahead, behind) in cursors.items():  # keep the showcase stretch clear of others
        for zone in ('park', 'sidewalk'):
            taken.append(_kerb_key(town, node, d, side, zone, (ahead + behind) / 2, ahead - behind))
    return poses, cls, taken


def _place_statics(town, rng, names, edges, ego_edge0, ego_along0):
    """Static objects on the ego's edges: the showcase first, the rest at random kerb positions
    (cones and barriers in lines) without overlapping."""
    poses, cls, taken = _place_showcase(town, rng, names, ego_edge0, ego_along0)
    remaining = {name: names.count(name) for name in names}  # boxes still to place per class
    for c in cls:
        remaining[DETECTION_CLASSES[c]] -= 1
    for name in names:
        if remaining[name] <= 0:
            continue  # placed in the showcase or by an earlier group of cones / barriers
        for _ in range(12):
            node, d = edges[rng.integers(len(edges))]
            _, _, _, lo, hi = _edge_frame(town, node, d)
            along = rng.uniform(lo, max(hi, lo + 1.0))
            side = 1.0 if rng.random() < 0.5 else -1.0
            zone = 'sidewalk' if name == 'pedestrian' or (name in C.CYCLES and rng.random() < 0.5) else 'park'
            count, spacing = 1, 0.0
            if name in GROUP:
                g_lo, g_hi, spacing = GROUP[name]
                count = min(int(rng.integers(g_lo, g_hi + 1)), remaining[name])
            size = C.CLASS_SIZE[C.class_index(name)]
            length = (size[0] if name == 'barrier' else size[1]) + (count - 1) * spacing
            key = _kerb_key(town, node, d, side, zone, along + (count - 1) * spacing / 2, length)
            if all(not _overlaps(key, other) for other in taken):
                taken.append(key)
                poses.extend(_static_pose(town, node, d, along + g * spacing, side, name, zone, rng)
                             for g in range(count))
                cls.extend([C.class_index(name)] * count)
                remaining[name] -= count
                break
        else:
            remaining[name] -= 1
    return np.asarray(poses, dtype=np.float64).reshape(-1, 3), np.asarray(cls, dtype=np.int64)


def _kerb_key(town, node, d, side, zone, centre, length):
    """Placement key in the edge's canonical direction (east/north), so both travel directions of
    one road compare on the same kerb."""
    node = (int(node[0]), int(node[1]))
    if d >= 2:
        p0, a, _, _, _ = _edge_frame(town, node, d)
        edge_len = float(np.linalg.norm(town.node_xy(node[0] + int(a[0]), node[1] + int(a[1])) - p0))
        node, d, side, centre = (node[0] + int(a[0]), node[1] + int(a[1])), d - 2, -side, edge_len - centre
    return node, d, side, zone, centre, length


def _overlaps(a, b) -> bool:
    """Two static placements on the same kerb zone whose extents along the edge overlap."""
    if a[:4] != b[:4]:
        return False
    return abs(a[4] - b[4]) < 0.5 * (a[5] + b[5]) + 0.8


def make_scene(town: Town, rng, duration: float, n_agents: int):
    """Ego track (1 agent) and the scene's annotated agents, both as `Tracks`."""
    n_i, n_j = len(town.xs), len(town.ys)
    n_moves = int(np.ceil(duration * 11.0 / 70.0)) + 3
    start = (int(rng.integers(1, n_i - 1)), int(rng.integers(1, n_j - 1)))
    path, s0, cruise, cons, (nodes, dirs, approach) = _mover(
        town, rng, C.class_index('car'), start, int(rng.integers(4)), n_moves, rng.uniform(0.1, 0.5))
    cruise = rng.uniform(6.5, 9.5)
    ego_len = 4.08
    ego_bank = PathBank([path])
    _, s_free, _ = simulate(ego_bank, [s0], [cruise], [cons], duration, [ego_len / 2])  # for placement
    s = s_free
    # Edges the ego drives along during the scene (plus one either side).
    bounds = np.concatenate([[0.0], approach, [np.inf]])
    used = [m for m in range(len(dirs)) if bounds[m] < s[0, -1] + 40.0]
    edges = [(nodes[m], dirs[m]) for m in used] + [(nodes[m + 1], (dirs[m] + 2) % 4) for m in used]
    ego_xy0 = ego_bank.lookup(np.array([0]), np.array([s0]))[0][0]
    p0, a, _, _, _ = _edge_frame(town, nodes[0], dirs[0])
    counts = C.agent_counts(n_agents, rng)
    names, moving = [], []
    for c, n in enumerate(counts):
        for k in range(n):
            name = DETECTION_CLASSES[c]
            moves = k > 0 and rng.random() < C.MOVING_SHARE[c]
            (moving if moves else names).append(name)
    st_pose, st_cls = _place_statics(town, rng, names, edges, (nodes[0], dirs[0]),
                                     float((ego_xy0 - p0) @ a))
    paths, s_start, speeds, constraints, mv_cls = [], [], [], [], []
    for name in moving:
        c = C.class_index(name)
        for _ in range(10):
            node = nodes[min(int(rng.integers(len(used) + 1)), len(nodes) - 1)]
            if rng.random() < 0.3:  # mostly on the ego's own roads, some one block away
                node = (int(np.clip(node[0] + rng.integers(-1, 2), 0, n_i - 1)),
                        int(np.clip(node[1] + rng.integers(-1, 2), 0, n_j - 1)))
            out = _mover(town, rng, c, node, int(rng.integers(4)), n_moves, rng.random())
            xy0 = np.interp(out[1], out[0][2], out[0][0][:, 0]), np.interp(out[1], out[0][2], out[0][0][:, 1])
            if np.hypot(xy0[0] - ego_xy0[0], xy0[1] - ego_xy0[1]) > 12.0:
                break
        paths.append(out[0]), s_start.append(out[1]), speeds.append(out[2])
        constraints.append(out[3]), mv_cls.append(c)
    mv_cls = np.asarray(mv_cls, dtype=np.int64)
    # simulate the ego (row 0) and all movers together so they keep their distance
    bank = PathBank([path] + paths)
    half_len = np.r_[ego_len / 2, C.CLASS_SIZE[mv_cls, 1] / 2]
    half_wid = np.r_[0.9, C.CLASS_SIZE[mv_cls, 0] / 2]
    follows = np.r_[True, mv_cls != C.class_index('pedestrian')]
    sim_t, sim_s, sim_v = simulate(bank, [s0] + s_start, [cruise] + speeds, [cons] + constraints, duration,
                                   half_len, half_wid, follows)
    ego = Tracks(cls=np.array([0]), size=np.array([[1.73, ego_len, 1.56]]), moving=np.ones(1, bool), bank=bank,
                 path_row=np.zeros(1, np.int64), static_pose=np.zeros((1, 3)), sim_t=sim_t, sim_s=sim_s[:1],
                 sim_v=sim_v[:1])
    cls = np.concatenate([st_cls, mv_cls])
    n_st = len(st_cls)
    size = C.CLASS_SIZE[cls] * rng.uniform(0.92, 1.08, (len(cls), 1)) * rng.uniform(0.97, 1.03, (len(cls), 3))
    tracks = Tracks(cls=cls, size=size, moving=np.r_[np.zeros(n_st, bool), np.ones(len(mv_cls), bool)],
                    bank=bank, path_row=np.r_[np.full(n_st, -1), 1 + np.arange(len(mv_cls))],
                    static_pose=np.concatenate([st_pose, np.zeros((len(mv_cls), 3))]), sim_t=sim_t,
                    sim_s=np.concatenate([np.zeros((n_st, len(sim_t))), sim_s[1:]]),
                    sim_v=np.concatenate([np.zeros((n_st, len(sim_t))), sim_v[1:]]))
    return ego, tracks


