"""One indoor scene: a rectangular room with a door into a corridor along its +y wall, furniture and
clutter placed without overlap (footprints 0.1 m apart), floor and ceiling; the `Scene` to ray cast."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import Point, box as shapely_box
from shapely.ops import unary_union

from ..core.scene import Scene
from .objects import (BUILDERS, CEILING_ID, FLOOR_ID, INDOOR_CLASSES, WALL_HEIGHT, WALL_THICKNESS, IndoorObject,
                      door_object, make_object, wall_object)

CORRIDOR_WIDTH = 1.5
DOOR_GAP = 0.9
GAP = 0.1             # m between footprints
SENSOR_CLEARANCE = 0.4
# objects per room (min, max) by class; shelves and cabinets stand against a wall
COUNTS = {'table': (1, 2), 'chair': (2, 4), 'shelf': (1, 2), 'cabinet': (1, 2), 'person': (0, 2), 'robot': (0, 1),
          'misc': (2, 4)}
AGAINST_WALL = ('shelf', 'cabinet')


@dataclass
class IndoorLayout:
    objects: list          # IndoorObject, instance id = position + 1
    room: tuple            # half sizes (hx, hy) of the room interior, centred on the origin
    free: object           # shapely: where the sensor may stand

    def scene(self) -> Scene:
        """The ray-cast scene: every part with semantic = class + 1 and its instance id, plus floor and ceiling."""
        sc = Scene()
        hx, hy = self.room
        y_lo, y_hi = -hy - 0.5, hy + 2 * WALL_THICKNESS + CORRIDOR_WIDTH + 0.5
        span = np.array([0.0, (y_lo + y_hi) / 2, 0.0, y_hi - y_lo, 2 * hx + 1.0, 0.1, 0.0])  # w along y, l along x
        sc.add('box', span + [0, 0, -0.05, 0, 0, 0, 0], FLOOR_ID, 0)
        sc.add('box', span + [0, 0, WALL_HEIGHT + 0.05, 0, 0, 0, 0], CEILING_ID, 0)
        for i, obj in enumerate(self.objects):
            for kind, params in obj.parts:
                sc.add(kind, params, obj.cls + 1, i + 1)
        return sc


def _walls(rng, hx, hy):
    """Room and corridor walls (wall centre lines) and the door leaf in the +y wall."""
    t = WALL_THICKNESS / 2
    door_x = rng.uniform(-hx + 0.3, hx - 0.3 - DOOR_GAP)
    wy, cy = hy + t, hy + 2 * t + CORRIDOR_WIDTH + t  # the shared wall and the corridor's far wall
    ex = hx + 2 * t
    segments = [(-ex, -hy - t, ex, -hy - t), (-hx - t, -hy, -hx - t, cy - t), (hx + t, -hy, hx + t, cy - t),
                (-hx, wy, door_x, wy), (door_x + DOOR_GAP, wy, hx, wy), (-ex, cy, ex, cy)]
    objs = [wall_object(*s) for s in segments]
    objs.append(door_object(door_x + 0.01, hy - 0.03, -rng.uniform(0.2, 0.5 * np.pi)))
    corridor = shapely_box(-hx, hy + WALL_THICKNESS, hx, hy + WALL_THICKNESS + CORRIDOR_WIDTH)
    return objs, corridor


def _wall_pose(rng, hx, hy, depth):
    """A pose with the object's back (-x) against a random room wall."""
    side = int(rng.integers(4))
    along = rng.uniform(-0.6, 0.6)
    if side < 2:
        sign = 1 - 2 * side
        return along * hx, -sign * (hy - depth / 2 - GAP - 0.01), np.pi / 2 * sign
    sign = 1 - 2 * (side - 2)
    return -sign * (hx - depth / 2 - GAP - 0.01), along * hy, 0.0 if sign > 0 else np.pi


def _place(rng, name, hx, hy, region, taken, tries=30):
    parts = BUILDERS[name](rng)
    for _ in range(tries):
        if name in AGAINST_WALL:
            depth = max(abs(p[0]) + (p[4] / 2 if k == 'box' else 0) for k, p in parts) * 2
            x, y, yaw = _wall_pose(rng, hx, hy, depth)
        else:
            x0, y0, x1, y1 = region.bounds
            x, y, yaw = rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)
        obj = make_object(INDOOR_CLASSES.index(name), parts, x, y, yaw)
        if region.contains(obj.footprint) and not obj.footprint.buffer(GAP).intersects(taken):
            return obj
    return None


def build_layout(rng, room_size=None) -> IndoorLayout:
    """A random room: interior (2 hx) x (2 hy) m from `room_size` or 5-7 x 4-6 m, corridor, objects."""
    w, d = room_size if room_size is not None else (rng.uniform(5.0, 7.0), rng.uniform(4.0, 6.0))
    if w < 2.5 or d < 2.0:
        raise ValueError(f'indoor room_size={room_size}: need at least 2.5 x 2.0 m (the door gap and the sensor)')
    hx, hy = w / 2, d / 2
    objects, corridor = _walls(rng, hx, hy)
    room = shapely_box(-hx, -hy, hx, hy)
    taken = unary_union([o.footprint for o in objects])
    for name, (lo, hi) in COUNTS.items():
        for _ in range(int(rng.integers(lo, hi + 1))):
            region = corridor if name in ('person', 'robot', 'misc') and rng.random() < 0.25 else room
            obj = _place(rng, name, hx, hy, region, taken)
            if obj is not None:
                objects.append(obj)
                taken = taken.union(obj.footprint)
    free = room.buffer(-SENSOR_CLEARANCE).difference(taken.buffer(SENSOR_CLEARANCE))
    return IndoorLayout(objects, (hx, hy), free)


def sensor_poses(rng, layout: IndoorLayout, n: int) -> np.ndarray:
    """n poses (x, y, yaw) in the free space of the room (uniform by rejection)."""
    if layout.free.is_empty or layout.free.area < 1e-3:
        raise RuntimeError(f'indoor room {2 * layout.room[0]:.1f} x {2 * layout.room[1]:.1f} m has no free floor '
                           f'{SENSOR_CLEARANCE} m from every object for the sensor')
    x0, y0, x1, y1 = layout.free.bounds
    out = []
    while len(out) < n:
        xy = rng.uniform((x0, y0), (x1, y1), size=(64, 2))
        out += [p for p in xy if layout.free.contains(Point(p))]
    xy = np.array(out[:n])
    return np.concatenate([xy, rng.uniform(-np.pi, np.pi, (n, 1))], 1)


def footprint_rings(obj: IndoorObject) -> list:
    """The footprint's outer rings as lists of [x, y] (one per connected part)."""
    geoms = getattr(obj.footprint, 'geoms', [obj.footprint])
    return [[[round(float(x), 5), round(float(y), 5)] for x, y in g.exterior.coords[:-1]] for g in geoms]
