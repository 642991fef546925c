"""A world snapshot to ray cast: terrain (height field) plus solids of several kinds, each with
semantic and instance ids; `cast` returns the nearest hit of every ray over all of them."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .heightfield import HeightField
from .primitives import HIT, N_PARAMS, bounding_spheres, normals
from .raycast import _slab, face_normals

KINDS = ('box', 'sphere', 'ellipsoid', 'cylinder', 'capsule')  # kind code = index + 1 (0 = terrain)
RAY_PAIRS_PER_CHUNK = 1 << 21  # rays x solids tested at once (bounds the temporary arrays)


@dataclass
class Solids:
    """n solids of one kind: parameter rows (see primitives.py; boxes x, y, z, w, l, h, yaw)."""

    params: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray

    @classmethod
    def of(cls, kind: str, params, semantic, instance) -> 'Solids':
        params = np.asarray(params, dtype=np.float64).reshape(-1, N_PARAMS[kind])
        n = len(params)
        sem = np.broadcast_to(np.asarray(semantic, dtype=np.uint8), (n,)).copy()
        inst = np.broadcast_to(np.asarray(instance, dtype=np.int64), (n,)).copy()
        return cls(params, sem, inst)


@dataclass
class Scene:
    terrain: HeightField | None = None
    solids: dict = field(default_factory=dict)  # kind -> Solids

    def add(self, kind: str, params, semantic, instance) -> None:
        """Append solids of `kind` with their semantic id(s) and instance id(s)."""
        if kind not in KINDS:
            raise ValueError(f'solid kind {kind!r}: expected one of {KINDS}')
        new = Solids.of(kind, params, semantic, instance)
        old = self.solids.get(kind)
        if old is not None:
            new = Solids(np.concatenate([old.params, new.params]), np.concatenate([old.semantic, new.semantic]),
                         np.concatenate([old.instance, new.instance]))
        self.solids[kind] = new


@dataclass
class Hits:
    """Per ray: t (inf = none), kind code (-1 none, 0 terrain, 1 + KINDS index), index within its
    kind, semantic id (0 none), instance id (0 terrain / none), unit normal (P, 3)."""

    t: np.ndarray
    kind: np.ndarray
    index: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    normal: np.ndarray


def _nearest(origin, dirs, kind: str, params: np.ndarray, t_best: np.ndarray):
    """Nearest solid of one kind per ray nearer than t_best: t (P,), index (P,).  Only the
    ray-solid pairs whose ray passes through the solid's bounding sphere before t_best are
    tested exactly (the pair test is vectorised, in chunks of solids)."""
    n_rays = len(dirs)
    best_t, best_i = np.full(n_rays, np.inf), np.full(n_rays, -1, dtype=np.int64)
    centre, radius = bounding_spheres(kind, params)
    o = np.broadcast_to(np.asarray(origin, dtype=np.float64), dirs.shape)
    dd = (dirs * dirs).sum(1)
    inv_len = 1 / np.sqrt(dd)
    od, oo = (o * dirs).sum(1), (o * o).sum(1)
    chunk = max(1, RAY_PAIRS_PER_CHUNK // max(n_rays, 1))
    for s0 in range(0, len(params), chunk):
        c, r = centre[s0:s0 + chunk], radius[None, s0:s0 + chunk]
        # |c - o|^2 and the closest approach t of each (ray, sphere) as matrix products
        along = (dirs @ c.T - od[:, None]) / dd[:, None]
        dist2 = (c * c).sum(1)[None] - 2 * (o @ c.T) + oo[:, None]
        miss2 = dist2 - along ** 2 * dd[:, None]
        near = along - r * inv_len[:, None]
        ray, sol = np.nonzero((miss2 <= r * r) & (along + r * inv_len[:, None] > 0) & (near < t_best[:, None]))
        if not len(ray):
            continue
        sol = sol + s0
        if kind == 'box':
            t = _box_pairs(o[ray], dirs[ray], params[sol])
        else:
            t = HIT[kind](o[ray], dirs[ray], params[sol])
        order = np.lexsort((t, ray))
        first = order[np.r_[True, ray[order][1:] != ray[order][:-1]]]
        win = first[t[first] < best_t[ray[first]]]
        best_t[ray[win]], best_i[ray[win]] = t[win], sol[win]
    return best_t, best_i


def _box_pairs(o, d, boxes):
    """t (Q,) of ray-box pairs (slab test in the box frame; inf = miss)."""
    cos, sin = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rel = o - boxes[:, :3]
    o_l = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], 1)
    d_l = np.stack([cos * d[:, 0] + sin * d[:, 1], -sin * d[:, 0] + cos * d[:, 1], d[:, 2]], 1)
    half = np.stack([boxes[:, 4], boxes[:, 3], boxes[:, 5]], 1) / 2
    return _slab(o_l[:, None], d_l[:, None], half[:, None])[0][:, 0]


def cast(scene: Scene, origin, dirs: np.ndarray, max_t: float = 100.0) -> Hits:
    """Nearest hit of rays o + t d (t in units of d) over the terrain and every solid kind, up to
    `max_t` metres along each ray."""
    n = len(dirs)
    t = np.full(n, np.inf)
    kind, index = np.full(n, -1, dtype=np.int8), np.full(n, -1, dtype=np.int64)
    if scene.terrain is not None:
        t = scene.terrain.intersect(origin, dirs, max_t)
        kind[np.isfinite(t)] = 0
    for code, name in enumerate(KINDS, start=1):
        solids = scene.solids.get(name)
        if solids is None or not len(solids.params):
            continue
        t_k, i_k = _nearest(origin, dirs, name, solids.params, t * np.ones(n))
        better = t_k < t
        t, kind, index = np.where(better, t_k, t), np.where(better, code, kind), np.where(better, i_k, index)
    far = t * np.linalg.norm(dirs, axis=1) > max_t
    t[far], kind[far], index[far] = np.inf, -1, -1
    return _describe(scene, origin, dirs, t, kind, index)


def _describe(scene, origin, dirs, t, kind, index) -> Hits:
    """Semantic, instance ids and normals of the hits."""
    n = len(t)
    sem, inst = np.zeros(n, dtype=np.uint8), np.zeros(n, dtype=np.int64)
    normal = np.zeros((n, 3))
    o = np.broadcast_to(np.asarray(origin, dtype=np.float64), dirs.shape)
    ground = kind == 0
    if ground.any():
        p = o[ground] + t[ground, None] * dirs[ground]
        sem[ground] = scene.terrain.lookup(scene.terrain.semantic, p[:, 0], p[:, 1])
        normal[ground] = scene.terrain.normal(p[:, 0], p[:, 1])
    for code, name in enumerate(KINDS, start=1):
        sel = kind == code
        if not sel.any():
            continue
        solids, idx = scene.solids[name], index[sel]
        sem[sel], inst[sel] = solids.semantic[idx], solids.instance[idx]
        p = o[sel] + t[sel, None] * dirs[sel]
        if name == 'box':
            normal[sel] = _box_normals(solids.params, idx, p)
        else:
            normal[sel] = normals(name, solids.params[idx], p)
    return Hits(t, kind, index, sem, inst, normal)


def _box_normals(boxes, idx, points):
    """Normals of box hits from the face the local hit point lies on."""
    b = boxes[idx]
    cos, sin = np.cos(b[:, 6]), np.sin(b[:, 6])
    rel = points - b[:, :3]
    local = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], 1)
    half = np.stack([b[:, 4], b[:, 3], b[:, 5]], 1) / 2
    axis = np.abs(local / half).argmax(1)
    face = 2 * axis + (np.take_along_axis(local, axis[:, None], 1)[:, 0] > 0)
    return face_normals(boxes, idx, face)
