"""Analytic ray intersections of solids beyond boxes: spheres, ellipsoids, cylinders, capsules.

Parameter rows (one row per solid, global frame, metres):
  sphere    (N, 4): x, y, z, r
  ellipsoid (N, 7): x, y, z, a, b, c, yaw   (semi-axes along the yawed local x, y and z)
  cylinder  (N, 6): x, y, z, r, h, yaw      (vertical axis, z is the centre; yaw only turns its texture)
  capsule   (N, 7): x0, y0, z0, x1, y1, z1, r (segment end points and radius, any orientation)
Rays are o + t d with d of any length (t is in units of d); rays starting inside a solid ignore it.
Each `hit_*(o, d, params)` broadcasts o (..., 3), d (..., 3) and params (..., k) against each other
and returns t of the broadcast shape (inf = miss): all rays x all solids, or ray-solid pairs.
"""
from __future__ import annotations

import numpy as np

T_EPS = 1e-6


def _rotate_z(v: np.ndarray, cos, sin) -> np.ndarray:
    """v (..., 3) rotated by the angle whose cos / sin broadcast against v[..., 0]."""
    x, y = cos * v[..., 0] - sin * v[..., 1], sin * v[..., 0] + cos * v[..., 1]
    return np.stack([x, y, np.broadcast_to(v[..., 2], x.shape)], -1)


def _near_root(a, b, c):
    """Smaller root t of a t^2 + 2 b t + c = 0 where it is > T_EPS and real, else inf."""
    disc = b * b - a * c
    with np.errstate(invalid='ignore', divide='ignore'):
        t = (-b - np.sqrt(disc)) / a
    return np.where((disc >= 0) & (a > 0) & (t > T_EPS) & (c > 0), t, np.inf)


def hit_ellipsoid(origin: np.ndarray, dirs: np.ndarray, params: np.ndarray) -> np.ndarray:
    """t (P, n) of rays against yaw-rotated ellipsoids (a unit sphere after an affine map)."""
    cos, sin = np.cos(params[..., 6]), np.sin(params[..., 6])
    axes = params[..., 3:6]
    o = _rotate_z(origin - params[..., :3], cos, -sin) / axes
    d = _rotate_z(dirs, cos, -sin) / axes
    return _near_root((d * d).sum(-1), (o * d).sum(-1), (o * o).sum(-1) - 1.0)


def hit_sphere(origin: np.ndarray, dirs: np.ndarray, params: np.ndarray) -> np.ndarray:
    """t (P, n) of rays against spheres."""
    o = origin - params[..., :3]
    return _near_root((dirs * dirs).sum(-1), (o * dirs).sum(-1), (o * o).sum(-1) - params[..., 3] ** 2)


def hit_cylinder(origin: np.ndarray, dirs: np.ndarray, params: np.ndarray) -> np.ndarray:
    """t (P, n) of rays against vertical capped cylinders (side quadratic, then the two caps)."""
    o = origin - params[..., :3]
    d = np.broadcast_to(dirs, np.broadcast_shapes(o.shape, dirs.shape))
    r2, half = params[..., 3] ** 2, params[..., 4] / 2
    o_xy, d_xy = o[..., :2], d[..., :2]
    c_side = (o_xy * o_xy).sum(-1) - r2
    t_side = _near_root((d_xy * d_xy).sum(-1), (o_xy * d_xy).sum(-1), np.where(c_side > 0, c_side, 1.0))
    inside_xy = c_side <= 0
    with np.errstate(divide='ignore', invalid='ignore'):  # inf * 0 on misses: masked below
        t_side = np.where(~inside_xy & (np.abs(o[..., 2] + t_side * d[..., 2]) <= half), t_side, np.inf)
        plane = np.where(o[..., 2] > 0, half, -half)
        t_cap = (plane - o[..., 2]) / d[..., 2]
        p = o_xy + t_cap[..., None] * d_xy
    ok_cap = (np.abs(o[..., 2]) > half) & (t_cap > T_EPS) & ((p * p).sum(-1) <= r2)
    return np.minimum(t_side, np.where(ok_cap, t_cap, np.inf))


def hit_capsule(origin: np.ndarray, dirs: np.ndarray, params: np.ndarray) -> np.ndarray:
    """t (P, n) of rays against capsules: the first entry into the union of the finite cylinder
    side and the two end spheres (each convex, so the union's entry is the smallest entry)."""
    pa, pb, r = params[..., 0:3], params[..., 3:6], params[..., 6]
    ba = pb - pa
    oa = origin - pa
    d = dirs
    baba, bard, baoa = (ba * ba).sum(-1), (ba * d).sum(-1), (ba * oa).sum(-1)
    dd, doa, oaoa = (d * d).sum(-1), (d * oa).sum(-1), (oa * oa).sum(-1)
    # side: |(oa + t d) x ba|^2 = r^2 |ba|^2 as a quadratic in t
    a = baba * dd - bard * bard
    b = baba * doa - baoa * bard
    c = baba * oaoa - baoa * baoa - r * r * baba
    t_side = _near_root(a, b, np.where(c > 0, c, 1.0))
    with np.errstate(invalid='ignore'):  # inf * 0 on misses: masked below
        along = baoa + t_side * bard
    t_side = np.where((c > 0) & (along > 0) & (along < baba), t_side, np.inf)
    ends = (np.concatenate([params[..., 0:3], params[..., 6:7]], -1),
            np.concatenate([params[..., 3:6], params[..., 6:7]], -1))
    t_end = np.minimum(hit_sphere(origin, dirs, ends[0]), hit_sphere(origin, dirs, ends[1]))
    return np.minimum(t_side, t_end)


def normals(kind: str, params: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Outward unit normals (P, 3) at surface points (P, 3) of the solids params (P, k)."""
    if kind == 'sphere':
        n = points - params[:, :3]
    elif kind == 'ellipsoid':
        cos, sin = np.cos(params[:, 6]), np.sin(params[:, 6])
        local = _rotate_z(points - params[:, :3], cos, -sin) / params[:, 3:6] ** 2
        n = _rotate_z(local, cos, sin)
    elif kind == 'cylinder':
        rel = points - params[:, :3]
        cap = np.abs(rel[:, 2]) >= params[:, 4] / 2 - 1e-6
        n = np.where(cap[:, None], np.stack([0 * rel[:, 0], 0 * rel[:, 0], np.sign(rel[:, 2])], 1),
                     rel * np.array([1.0, 1.0, 0.0]))
    elif kind == 'capsule':
        pa, ba = params[:, 0:3], params[:, 3:6] - params[:, 0:3]
        s = np.clip(((points - pa) * ba).sum(1) / np.maximum((ba * ba).sum(1), 1e-12), 0, 1)
        n = points - (pa + s[:, None] * ba)
    else:
        raise ValueError(f'primitive kind {kind!r}: expected one of {sorted(HIT)}')
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def bounding_spheres(kind: str, params: np.ndarray):
    """Centres (n, 3) and radii (n,) of spheres that contain each solid."""
    if kind == 'sphere':
        return params[:, :3], params[:, 3]
    if kind == 'ellipsoid':
        return params[:, :3], params[:, 3:6].max(1)
    if kind == 'cylinder':
        return params[:, :3], np.hypot(params[:, 3], params[:, 4] / 2)
    if kind == 'capsule':
        return (params[:, 0:3] + params[:, 3:6]) / 2, np.linalg.norm(params[:, 3:6] - params[:, 0:3], axis=1) / 2 + params[:, 6]
    if kind == 'box':
        return params[:, :3], np.linalg.norm(params[:, 3:6], axis=1) / 2
    raise ValueError(f'primitive kind {kind!r}: expected one of {sorted(N_PARAMS)}')


HIT = {'sphere': hit_sphere, 'ellipsoid': hit_ellipsoid, 'cylinder': hit_cylinder, 'capsule': hit_capsule}
N_PARAMS = {'sphere': 4, 'ellipsoid': 7, 'cylinder': 6, 'capsule': 7, 'box': 7}
