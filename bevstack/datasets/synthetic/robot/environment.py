"""One robot environment (industrial, urban or natural): a 0.1 m height field with ramps, steps,
rubble and tall grass, a clear corridor along x (|y| <= CORRIDOR) that every trajectory drives,
and solids: trees, bushes, rocks, logs, containers, buildings, vehicles, people, and the two
overhangs of the gap rule: a 0.75 m table (no gap: an obstacle) and a 2.5 m bridge over the
corridor (a gap: free space under a ceiling).  Flat floor at z = 0 outside the terrain features."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.heightfield import HeightField
from ..core.scene import Scene
from .classes import ID

KINDS = ('industrial', 'urban', 'natural')
RES = 0.1            # m per height-field node
HALF = 24.0          # the environment spans [-HALF, HALF]^2 m
CORRIDOR = 1.3       # m: half width kept free of obstacles around y = 0
# m from the corridor centre line to an object's position (its footprint stays outside the corridor)
LATERAL_MIN = dict(building=7.5, container=5.0, vehicle=3.8, tree=2.5, bush=2.8, rock=2.2, log=3.4, person=1.9, pole=1.8)
TABLE_TOP = 0.75     # m
BRIDGE_UNDERSIDE = 2.5  # m
FLOOR = {'industrial': (ID['concrete'], ID['asphalt']), 'urban': (ID['sidewalk'], ID['asphalt']),
         'natural': (ID['grass'], ID['dirt_path'])}  # (ground, corridor)


@dataclass
class Environment:
    name: str
    kind: str
    scene: Scene
    field: HeightField
    tables: list = field(default_factory=list)    # (x, y, top z)
    bridges: list = field(default_factory=list)   # (x, y, underside z)


def _free_spots(rng, n, keep_out, lateral=(1.8, 12.0)):
    """n (x, y) positions beside the corridor, at least 2.5 m from every point of `keep_out`."""
    out = []
    for _ in range(40 * n):
        if len(out) == n:
            break
        x, y = rng.uniform(-HALF + 2, HALF - 2), rng.choice([-1, 1]) * rng.uniform(*lateral)
        if all(np.hypot(x - kx, y - ky) > 2.5 for kx, ky in keep_out):
            out.append((x, y))
            keep_out.append((x, y))
    return out


def _terrain(rng, kind, keep_out):
    """Heights and semantic layer: floor, corridor, ramps, steps, rubble and tall-grass patches."""
    n = int(2 * HALF / RES) + 1
    coords = -HALF + np.arange(n) * RES
    gx, gy = np.meshgrid(coords, coords, indexing='ij')
    heights = np.zeros((n, n))
    ground, corridor = FLOOR[kind]
    sem = np.full((n, n), ground, dtype=np.uint8)
    sem[np.abs(gy) <= CORRIDOR + 0.4] = corridor
    if kind == 'natural':
        sem[(np.abs(gy) > CORRIDOR + 0.4) & (rng.random((n, n)) < 0.08)] = ID['gravel']
    counts = {'industrial': (3, 3, 3, 0), 'urban': (2, 3, 2, 1), 'natural': (2, 2, 3, 4)}[kind]
    for (x, y), what in zip(_free_spots(rng, sum(counts), keep_out),
                            ['ramp'] * counts[0] + ['step'] * counts[1] + ['rubble'] * counts[2] + ['grass'] * counts[3]):
        u, v = np.where(np.abs(gy) > CORRIDOR + 0.6, gx - x, np.inf), gy - y  # the corridor stays flat
        if what == 'ramp':  # 3 m slope up to a 1.5 m plateau, then a vertical drop
            top = rng.uniform(0.3, 0.7)
            box = (u >= -2.25) & (u <= 2.25) & (np.abs(v) <= 1.2)
            heights[box] = np.clip((u[box] + 2.25) / 3.0, 0, 1) * top
            sem[box] = np.where(u[box] < 0.75, ID['ramp'], ID['concrete'])
        elif what == 'step':
            h = rng.uniform(0.12, 0.4)
            box = (np.abs(u) <= rng.uniform(1.0, 2.0)) & (np.abs(v) <= rng.uniform(1.0, 2.0))
            heights[box] += h
            sem[box] = ID['step']
        elif what == 'rubble':
            r = rng.uniform(1.2, 2.0)
            disc = u ** 2 + v ** 2 <= r * r
            heights[disc] += rng.uniform(0.0, 0.12, int(disc.sum()))
            sem[disc] = ID['rubble']
        else:
            r = rng.uniform(1.5, 3.0)
            disc = u ** 2 + v ** 2 <= r * r
            heights[disc] += 0.15 + rng.uniform(0.0, 0.25, int(disc.sum()))
            sem[disc] = ID['tall_grass']
    return HeightField(-HALF, -HALF, RES, heights, sem)


def add_table(scene: Scene, x: float, y: float, rng, instance: int = 1) -> None:
    """A table beside the corridor: a 4 cm top whose upper face is at TABLE_TOP, on 4 legs."""
    w, l = rng.uniform(0.8, 1.2), rng.uniform(1.2, 1.8)
    scene.add('box', [x, y, TABLE_TOP - 0.02, w, l, 0.04, 0.0], ID['table'], instance)
    legs = [[x + sx * (l / 2 - 0.06), y + sy * (w / 2 - 0.06), (TABLE_TOP - 0.04) / 2, 0.03, TABLE_TOP - 0.04, 0.0]
            for sx in (-1, 1) for sy in (-1, 1)]
    scene.add('cylinder', legs, ID['table'], instance)


def add_bridge(scene: Scene, x: float, instance: int = 2) -> None:
    """A 3 m wide, 8 m long deck across the corridor at x, underside at BRIDGE_UNDERSIDE, two piers."""
    scene.add('box', [x, 0.0, BRIDGE_UNDERSIDE + 0.15, 8.0, 3.0, 0.3, 0.0], ID['bridge'], instance)
    scene.add('box', [[x, s * 3.6, BRIDGE_UNDERSIDE / 2, 0.6, 2.4, BRIDGE_UNDERSIDE, 0.0] for s in (-1, 1)],
              ID['bridge'], instance)


def _objects(rng, scene, field, kind, keep_out):
    """Trees, bushes, rocks, logs, containers, buildings, vehicles, people (instance ids from 10)."""
    plan = {'industrial': dict(container=5, vehicle=2, person=2, tree=2, bush=2, pole=3, rock=2),
            'urban': dict(building=4, vehicle=3, person=4, tree=5, bush=4, pole=4),
            'natural': dict(tree=10, bush=8, rock=5, log=3, person=1)}[kind]
    inst = 10
    for what, n in plan.items():
        for x, y in _free_spots(rng, n, keep_out, (LATERAL_MIN[what], 14.0)):
            z, yaw = float(field.height(x, y)), rng.uniform(0, np.pi)
            inst += 1
            if what == 'tree':
                h, c = rng.uniform(2.0, 3.5), rng.uniform(0.8, 1.6)
                scene.add('cylinder', [x, y, z + h / 2, rng.uniform(0.12, 0.25), h, 0.0], ID['trunk'], inst)
                scene.add('ellipsoid', [x, y, z + h + 0.6 * c, c, c, 1.2 * c, yaw], ID['foliage'], inst)
            elif what == 'bush':
                s = rng.uniform(0.4, 1.0)
                scene.add('ellipsoid', [x, y, z + 0.3 * s, 1.3 * s, s, 0.8 * s, yaw], ID['bush'], inst)
            elif what == 'rock':
                s = rng.uniform(0.3, 0.8)
                scene.add('ellipsoid', [x, y, z + 0.1 * s, 0.8 * s, 0.6 * s, 0.5 * s, yaw], ID['rock'], inst)
            elif what == 'log':
                a, r = rng.uniform(0.8, 1.8), rng.uniform(0.12, 0.2)
                scene.add('capsule', [x - a * np.cos(yaw), y - a * np.sin(yaw), z + r,
                                      x + a * np.cos(yaw), y + a * np.sin(yaw), z + r, r], ID['log'], inst)
            elif what in ('container', 'building', 'vehicle'):
                w, l, h = {'container': (2.4, 6.0, 2.6), 'building': (6.0, 8.0, 8.0), 'vehicle': (1.8, 4.3, 1.5)}[what]
                scene.add('box', [x, y, z + h / 2, w, l, h, yaw if what != 'building' else 0.0], ID[what], inst)
            elif what == 'person':
                scene.add('capsule', [x, y, z + 0.25, x, y, z + 1.5, 0.22], ID['person'], inst)
            else:
                scene.add('cylinder', [x, y, z + 2.0, 0.08, 4.0, 0.0], ID['pole'], inst)


def build_environment(name: str, kind: str, rng) -> Environment:
    """The scene of environment `name` of `kind`; the table and bridge positions are recorded."""
    if kind not in KINDS:
        raise ValueError(f'robot environment kind {kind!r}: expected one of {KINDS}')
    table = (float(rng.uniform(-4.0, 4.0)), float(rng.choice([-1, 1]) * 2.4))
    bridge_x = float(rng.uniform(4.0, 7.0) * rng.choice([-1, 1]))
    keep_out = [table, (bridge_x, 0.0), (bridge_x, 3.6), (bridge_x, -3.6), (bridge_x, 1.8), (bridge_x, -1.8)]
    field_ = _terrain(rng, kind, keep_out)
    scene = Scene(terrain=field_)
    env = Environment(name, kind, scene, field_, tables=[(*table, TABLE_TOP)],
                      bridges=[(bridge_x, 0.0, BRIDGE_UNDERSIDE)])
    add_table(scene, *table, rng)
    add_bridge(scene, bridge_x)
    _objects(rng, scene, field_, kind, keep_out)
    return env
