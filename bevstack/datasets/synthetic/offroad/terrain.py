"""One off-road scene's terrain: a winding dirt or gravel track with a semi-road margin band on
grass, road-textured footprints at its edge (flat wide spots, or in non-drivable scenes mounds,
steps and steep banks that only their geometry tells from the road), and trees, bushes, rocks and
logs as solids.  Coordinates: the track runs along +x from x = 0."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from ..core.heightfield import HeightField
from ..core.scene import Scene

RES = 0.1  # m per height-field node
# drivability labels of the label PNGs
BACKGROUND, ROAD, SEMI_ROAD, IGNORE = 0, 1, 2, 255
# semantic / material ids of the semantic PNGs (0 = sky)
DIRT, GRAVEL, GRASS, MARGIN, TRUNK, FOLIAGE, ROCK, LOG = 1, 2, 3, 4, 10, 11, 12, 13
PALETTE = np.zeros((256, 3))
PALETTE[[DIRT, GRAVEL, GRASS, MARGIN, TRUNK, FOLIAGE, ROCK, LOG]] = [
    [150, 112, 78], [158, 152, 140], [76, 120, 52], [118, 118, 66], [92, 66, 44], [46, 92, 40],
    [120, 116, 110], [104, 80, 56]]
INTENSITY = np.zeros(256)
INTENSITY[[DIRT, GRAVEL, GRASS, MARGIN, TRUNK, FOLIAGE, ROCK, LOG]] = [30, 45, 12, 20, 25, 10, 50, 28]
PATCH_KINDS = ('mound', 'step', 'bank')


@dataclass
class Track:
    """Centre line y = sum a_k sin(w_k x + p_k); road half width and margin band width (m)."""

    amp: np.ndarray
    freq: np.ndarray
    phase: np.ndarray
    half_width: float
    margin: float

    def centre(self, x):
        x = np.asarray(x, dtype=np.float64)
        return (self.amp * np.sin(np.multiply.outer(x, self.freq) + self.phase)).sum(-1)

    def heading(self, x):
        x = np.asarray(x, dtype=np.float64)
        slope = (self.amp * self.freq * np.cos(np.multiply.outer(x, self.freq) + self.phase)).sum(-1)
        return np.arctan(slope)


@dataclass
class OffroadTerrain:
    field: HeightField
    label: np.ndarray       # (nx, ny) uint8 drivability label per node
    track: Track
    scene: Scene
    patches: list           # (kind, x, y) of the non-drivable patches


def make_track(rng) -> Track:
    freq = 2 * np.pi / rng.uniform([40.0, 90.0], [70.0, 160.0])
    return Track(amp=rng.uniform([0.8, 1.5], [2.0, 4.0]), freq=freq, phase=rng.uniform(0, 2 * np.pi, 2),
                 half_width=float(rng.uniform(0.9, 1.3)), margin=float(rng.uniform(0.3, 0.5)))


def build_terrain(rng, length: float, flat: bool, n_patches: int = 6, n_wide: int = 2) -> OffroadTerrain:
    """The terrain of one scene along `length` m of track (plus 40 m seen ahead).

    ``n_patches + n_wide`` road-textured footprints (mound, step and bank outlines) straddle the
    road edge; the margin band wraps around road and footprints alike.  `n_wide` of them stay flat
    and are road (wide spots of the track); the other `n_patches` carry relief and are labelled
    background, or are absent from a `flat` scene (the flat-only subset).  The shading ignores the
    relief (`HeightField.shade_heights`), so a patch differs from the road beside it in geometry
    only.  The same rng gives the same footprints, relief and vegetation whether `flat` or not."""
    x0, y0 = -12.0, -30.0
    xs = x0 + np.arange(int((length + 60.0) / RES) + 1) * RES
    ys = y0 + np.arange(int(60.0 / RES) + 1) * RES
    gx, gy = np.meshgrid(xs, ys, indexing='ij')
    track = make_track(rng)
    lateral = np.abs(gy - track.centre(xs)[:, None]) * np.cos(track.heading(xs))[:, None]
    base = _undulation(rng, gx, gy)
    road_mat = DIRT if rng.random() < 0.6 else GRAVEL
    road = lateral <= track.half_width
    prints = _footprints(rng, gx, gy, track, length, n_patches + n_wide)
    relief_ids = set(rng.permutation(len(prints))[:n_patches].tolist())
    if flat:
        prints = [fp for k, fp in enumerate(prints) if k not in relief_ids]
        relief_ids = set()
    textured = road | np.any([m for _, _, _, m, _ in prints], axis=0) if prints else road
    material = np.full(gx.shape, GRASS, dtype=np.uint8)
    label = np.full(gx.shape, BACKGROUND, dtype=np.uint8)
    margin = distance_transform_edt(~textured, sampling=RES) <= track.margin
    material[margin], label[margin] = MARGIN, SEMI_ROAD
    material[textured], label[textured] = road_mat, ROAD
    heights, patches = base.copy(), []
    for k in sorted(relief_ids):  # after the flat footprints: relief wins where two overlap
        kind, px, py, mask, bump = prints[k]
        heights += bump
        label[mask] = BACKGROUND
        patches.append((kind, px, py))
    field = HeightField(x0, y0, RES, heights, material, shade_heights=base if patches else None)
    scene = Scene(terrain=field)
    _add_vegetation(rng, scene, field, track, length)
    return OffroadTerrain(field, label, track, scene, patches)


def _undulation(rng, gx, gy):
    """Gentle low-frequency relief (slopes of a few degrees at most)."""
    h = np.zeros(gx.shape)
    for _ in range(3):
        k = rng.uniform(0.02, 0.06, 2) * 2 * np.pi
        h += rng.uniform(0.05, 0.15) * np.sin(k[0] * gx + rng.uniform(0, 6.3)) * np.cos(k[1] * gy + rng.uniform(0, 6.3))
    return h


def _footprints(rng, gx, gy, track, length, n):
    """`n` (kind, x, y, mask, relief) road-textured footprints beside the track: mound (a Gaussian
    bump's outline), step (a raised plateau with vertical edges), steep bank (30-45 deg up to a
    plateau).  Each starts `v0` inside the road (0.45 m from the centre line at least, so the ego's
    path stays clear) and reaches past the road edge."""
    out = []
    for k in range(n):
        kind = PATCH_KINDS[k % len(PATCH_KINDS)]
        px = rng.uniform(4.0, length + 25.0)
        side = rng.choice([-1.0, 1.0])
        v0 = rng.uniform(0.45, track.half_width)  # the inner edge, inside the road band
        edge = track.half_width
        c = track.centre(px)
        u = (gx - px)  # along the track (approximately)
        v = side * (gy - track.centre(gx[:, :1]))  # signed lateral distance, > 0 on the patch side
        if kind == 'mound':
            sig, height = rng.uniform(0.8, 1.4), rng.uniform(0.5, 1.0)
            dv = v0 + 2.6 * sig
            bump = height * np.exp(-(u ** 2 + (v - dv) ** 2) / (2 * sig ** 2)) * (v >= v0)
            mask = bump > 0.03
            py = c + side * dv
        elif kind == 'step':
            along, depth, height = rng.uniform(2.0, 4.0), rng.uniform(2.0, 3.5), rng.uniform(0.25, 0.5)
            mask = (np.abs(u) <= along / 2) & (v >= v0) & (v <= edge + depth)
            bump = np.where(mask, height, 0.0)
            py = c + side * (v0 + edge + depth) / 2
        else:
            along, slope, top = rng.uniform(4.0, 8.0), np.tan(np.deg2rad(rng.uniform(30.0, 45.0))), rng.uniform(0.8, 1.5)
            mask = (np.abs(u) <= along / 2) & (v >= v0) & (v <= edge + top / slope + 2.0)
            bump = np.where(mask, np.clip((v - v0) * slope, 0.0, top), 0.0)
            py = c + side * (v0 + top / slope / 2)
        out.append((kind, float(px), float(py), mask, bump))
    return out


def _add_vegetation(rng, scene: Scene, field: HeightField, track: Track, length: float):
    """Trees (trunk cylinder + ellipsoid crown), bushes and rocks (ellipsoids), logs (capsules),
    all at least 2.5 m outside the margin band; instance ids count from 1."""
    n = int(length / 2.0) + 20
    x = rng.uniform(-5.0, length + 40.0, n)
    side = rng.choice([-1.0, 1.0], n)
    off = track.half_width + track.margin + rng.uniform(2.5, 25.0, n)
    y = track.centre(x) + side * off
    z = field.height(x, y)
    kind = rng.choice(4, n, p=[0.35, 0.35, 0.2, 0.1])
    inst = np.arange(1, n + 1)
    tree, bush, rock, log = (kind == k for k in range(4))
    r_trunk, h_trunk = rng.uniform(0.12, 0.3, n), rng.uniform(2.0, 4.0, n)
    scene.add('cylinder', np.stack([x, y, z + h_trunk / 2, r_trunk, h_trunk, 0 * x], 1)[tree], TRUNK, inst[tree])
    crown = rng.uniform(1.0, 2.2, n)
    scene.add('ellipsoid', np.stack([x, y, z + h_trunk + 0.6 * crown, crown, crown * rng.uniform(0.8, 1.2, n),
                                     crown * 1.2, rng.uniform(0, np.pi, n)], 1)[tree], FOLIAGE, inst[tree])
    size = rng.uniform(0.4, 1.2, n)
    scene.add('ellipsoid', np.stack([x, y, z + 0.3 * size, size * 1.3, size, size * 0.8, rng.uniform(0, np.pi, n)],
                                    1)[bush], FOLIAGE, inst[bush])
    scene.add('ellipsoid', np.stack([x, y, z + 0.1 * size, size * 0.7, size * 0.5, size * 0.4,
                                     rng.uniform(0, np.pi, n)], 1)[rock], ROCK, inst[rock])
    yaw, half = rng.uniform(0, np.pi, n), rng.uniform(1.0, 2.5, n)
    r_log = rng.uniform(0.12, 0.25, n)
    ends = np.stack([x - half * np.cos(yaw), y - half * np.sin(yaw), z + r_log,
                     x + half * np.cos(yaw), y + half * np.sin(yaw), z + r_log, r_log], 1)
    scene.add('capsule', ends[log], LOG, inst[log])
