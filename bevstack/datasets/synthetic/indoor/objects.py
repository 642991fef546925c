"""Indoor objects built from the core primitives: each is a list of parts in its own frame, placed by
(x, y, yaw); its 3D box is the tight box of its parts in that frame and its footprint the union of the
parts' ground projections (exact for every primitive: a capsule projects to its segment's projection
grown by r, a vertical cylinder / sphere to a disc, a yawed ellipsoid to an ellipse)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely import affinity
from shapely.geometry import LineString, Point, box as shapely_box
from shapely.ops import unary_union

# the seed's 9 foreground classes (names ours); semantic id = index + 1
INDOOR_CLASSES = ('wall', 'door', 'table', 'chair', 'shelf', 'cabinet', 'person', 'robot', 'misc')
IRREGULAR_CLASSES = ('table', 'chair', 'person', 'misc')  # footprint differs from the box
FLOOR_ID, CEILING_ID = 10, 11
CIRCLE_SEGMENTS = 8  # per quarter circle (shapely's quad_segs)
WALL_HEIGHT, WALL_THICKNESS = 2.6, 0.1


@dataclass
class IndoorObject:
    """One instance: class index, parts [(kind, params row)] in the global frame, box (7,) x, y, z,
    w, l, h, yaw and the footprint (shapely geometry, global frame)."""

    cls: int
    parts: list
    box: np.ndarray
    footprint: object


def _part_footprint(kind: str, p):
    """Ground projection of one part (shapely, the part's frame = its parameters' frame)."""
    if kind == 'box':
        rect = shapely_box(-p[4] / 2, -p[3] / 2, p[4] / 2, p[3] / 2)
        return affinity.translate(affinity.rotate(rect, p[6], origin=(0, 0), use_radians=True), p[0], p[1])
    if kind in ('sphere', 'cylinder'):
        return Point(p[0], p[1]).buffer(p[3], quad_segs=CIRCLE_SEGMENTS)
    if kind == 'ellipsoid':
        disc = affinity.scale(Point(0, 0).buffer(1.0, quad_segs=CIRCLE_SEGMENTS), p[3], p[4], origin=(0, 0))
        return affinity.translate(affinity.rotate(disc, p[6], origin=(0, 0), use_radians=True), p[0], p[1])
    if kind == 'capsule':
        a, b = (p[0], p[1]), (p[3], p[4])
        shape = Point(a) if np.hypot(a[0] - b[0], a[1] - b[1]) < 1e-9 else LineString([a, b])
        return shape.buffer(p[6], quad_segs=CIRCLE_SEGMENTS)
    raise ValueError(f'part kind {kind!r}: expected box, sphere, ellipsoid, cylinder or capsule')


def _z_range(kind: str, p):
    if kind in ('box', 'cylinder'):
        half = (p[5] if kind == 'box' else p[4]) / 2
        return p[2] - half, p[2] + half
    if kind == 'sphere':
        return p[2] - p[3], p[2] + p[3]
    if kind == 'ellipsoid':
        return p[2] - p[5], p[2] + p[5]
    return min(p[2], p[5]) - p[6], max(p[2], p[5]) + p[6]


def _place_part(kind: str, p, x, y, yaw):
    """A part's parameters after turning its object by yaw about z and moving it to (x, y)."""
    c, s = np.cos(yaw), np.sin(yaw)
    q = np.array(p, dtype=np.float64)
    pairs = ((0, 1), (3, 4)) if kind == 'capsule' else ((0, 1),)
    for i, j in pairs:
        q[i], q[j] = x + c * p[i] - s * p[j], y + s * p[i] + c * p[j]
    if kind in ('box', 'cylinder', 'ellipsoid'):
        q[-1] = p[-1] + yaw
    return q


def make_object(cls: int, local_parts: list, x: float, y: float, yaw: float) -> IndoorObject:
    """Place parts given in the object's frame; the box is tight in that frame."""
    local = unary_union([_part_footprint(k, p) for k, p in local_parts])
    x0, y0, x1, y1 = local.bounds
    zs = np.array([_z_range(k, p) for k, p in local_parts])
    z0, z1 = zs[:, 0].min(), zs[:, 1].max()
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    c, s = np.cos(yaw), np.sin(yaw)
    box = np.array([x + c * cx - s * cy, y + s * cx + c * cy, (z0 + z1) / 2, y1 - y0, x1 - x0, z1 - z0, yaw])
    parts = [(k, _place_part(k, p, x, y, yaw)) for k, p in local_parts]
    footprint = affinity.translate(affinity.rotate(local, yaw, origin=(0, 0), use_radians=True), x, y)
    return IndoorObject(cls, parts, box, footprint)


def _legs(half_l, half_w, inset, r, h):
    """Four vertical cylinder legs of height h under a top of half sizes (half_l, half_w)."""
    return [('cylinder', (sx * (half_l - inset), sy * (half_w - inset), h / 2, r, h, 0.0))
            for sx in (-1, 1) for sy in (-1, 1)]


def table_parts(rng):
    """A legged table (rectangular, four legs) or a round one on a central column."""
    height = rng.uniform(0.70, 0.76)
    if rng.random() < 0.3:
        r = rng.uniform(0.35, 0.55)
        return [('cylinder', (0, 0, height - 0.02, r, 0.04, 0.0)), ('cylinder', (0, 0, (height - 0.04) / 2, 0.04, height - 0.04, 0.0)),
                ('cylinder', (0, 0, 0.02, 0.25, 0.04, 0.0))]
    l, w = rng.uniform(0.8, 1.6), rng.uniform(0.6, 0.9)
    return [('box', (0, 0, height - 0.02, w, l, 0.04, 0.0))] + _legs(l / 2, w / 2, 0.05, 0.025, height - 0.04)


def chair_parts(rng):
    """Seat on four thin legs with a back rest along the -x edge."""
    s, seat_h = rng.uniform(0.42, 0.5), rng.uniform(0.43, 0.48)
    return ([('box', (0, 0, seat_h, s, s, 0.05, 0.0)), ('box', (-s / 2 + 0.025, 0, seat_h + 0.25, s, 0.05, 0.45, 0.0))]
            + _legs(s / 2, s / 2, 0.03, 0.015, seat_h - 0.025))


def shelf_parts(rng):
    """An open shelf: two side boards, a back board and 4-5 shelf boards."""
    l, w, h = rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.6, 2.0)
    parts = [('box', (0, sy * (l / 2 - 0.01), h / 2, 0.02, w, h, 0.0)) for sy in (-1, 1)]
    parts.append(('box', (-w / 2 + 0.01, 0, h / 2, l, 0.02, h, 0.0)))
    n = int(rng.integers(4, 6))
    parts += [('box', (0, 0, 0.02 + k * (h - 0.04) / (n - 1), l - 0.04, w, 0.02, 0.0)) for k in range(n)]
    return parts


def cabinet_parts(rng):
    l, w, h = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.6), rng.uniform(0.8, 1.2)
    return [('box', (0, 0, h / 2, l, w, h, 0.0))]  # l along the wall (local y), w deep (local x)


def person_parts(rng):
    """Two capsule legs, an ellipsoid torso, a sphere head (standing, facing +x)."""
    height = rng.uniform(1.55, 1.9)
    hip, leg_r, gap = 0.5 * height, 0.07, rng.uniform(0.08, 0.12)
    stride = rng.uniform(-0.2, 0.2)
    legs = [('capsule', (sx * stride, sy * gap, leg_r, 0.0, sy * gap, hip, leg_r)) for sx, sy in ((1, 1), (-1, -1))]
    torso_c = 0.5 * (0.82 * height - 0.1 + hip)
    torso = ('ellipsoid', (0, 0, torso_c, 0.13, 0.22, 0.5 * (0.82 * height - 0.1 - hip), 0.0))
    head = ('sphere', (0.02, 0, 0.82 * height + 0.02, 0.1))
    return legs + [torso, head]


def robot_parts(rng):
    """A round mobile base with a box mast and a sensor sphere."""
    r, h = rng.uniform(0.2, 0.3), rng.uniform(0.25, 0.35)
    mast = rng.uniform(0.5, 0.9)
    return [('cylinder', (0, 0, h / 2 + 0.02, r, h, 0.0)), ('box', (-0.05, 0, h + mast / 2, 0.12, 0.12, mast, 0.0)),
            ('sphere', (-0.05, 0, h + mast + 0.06, 0.07))]


def misc_parts(rng):
    """Clutter: an L-shaped sofa, a potted plant, a bin, a ball or a carton."""
    kind = rng.choice(['sofa', 'plant', 'bin', 'ball', 'carton'], p=[0.3, 0.2, 0.2, 0.1, 0.2])
    if kind == 'sofa':
        a, b, d = rng.uniform(1.6, 2.2), rng.uniform(1.2, 1.6), rng.uniform(0.8, 0.9)
        return [('box', (0, 0, 0.22, d, a, 0.44, 0.0)),                              # seat along x
                ('box', (a / 2 - d / 2, -(b - d) / 2 - d / 2, 0.22, b - d, d, 0.44, 0.0)),  # the L's leg
                ('box', (0, d / 2 - 0.1, 0.6, 0.2, a, 0.4, 0.0))]                    # back rest
    if kind == 'plant':
        r = rng.uniform(0.15, 0.22)
        return [('cylinder', (0, 0, 0.2, r, 0.4, 0.0)), ('ellipsoid', (0, 0, 0.75, 1.4 * r, 1.2 * r, 0.4, rng.uniform(0, np.pi)))]
    if kind == 'bin':
        return [('cylinder', (0, 0, 0.3, rng.uniform(0.15, 0.25), 0.6, 0.0))]
    if kind == 'ball':
        r = rng.uniform(0.1, 0.3)
        return [('sphere', (0, 0, r, r))]
    l, w, h = rng.uniform(0.3, 0.7, size=3)
    return [('box', (0, 0, h / 2, w, l, h, 0.0))]


BUILDERS = {'table': table_parts, 'chair': chair_parts, 'shelf': shelf_parts, 'cabinet': cabinet_parts,
            'person': person_parts, 'robot': robot_parts, 'misc': misc_parts}


def wall_object(x0, y0, x1, y1) -> IndoorObject:
    """A wall segment between two floor points (thickness WALL_THICKNESS, height WALL_HEIGHT)."""
    length = float(np.hypot(x1 - x0, y1 - y0))
    part = ('box', (0, 0, WALL_HEIGHT / 2, WALL_THICKNESS, length, WALL_HEIGHT, 0.0))
    return make_object(INDOOR_CLASSES.index('wall'), [part], (x0 + x1) / 2, (y0 + y1) / 2,
                       float(np.arctan2(y1 - y0, x1 - x0)))


def door_object(hinge_x, hinge_y, yaw, width=0.88) -> IndoorObject:
    """A door leaf hinged at (hinge_x, hinge_y), pointing along yaw."""
    part = ('box', (width / 2, 0, 1.0, 0.04, width, 2.0, 0.0))
    return make_object(INDOOR_CLASSES.index('door'), [part], hinge_x, hinge_y, yaw)
