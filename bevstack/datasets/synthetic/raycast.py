"""Vectorised ray casting against the ground plane (z = 0) and yaw-rotated boxes (slab test)."""
from __future__ import annotations

import numpy as np


def cast_ground(origin: np.ndarray, dirs: np.ndarray, max_t: float) -> np.ndarray:
    """Ray parameter of the hit with z = 0 for rays o + t d; inf when missed or beyond max_t."""
    with np.errstate(divide='ignore', invalid='ignore'):
        t = -origin[2] / dirs[:, 2]
    return np.where((dirs[:, 2] < -1e-9) & (t < max_t), t, np.inf)


def cast_boxes(origin: np.ndarray, dirs: np.ndarray, boxes: np.ndarray, chunk: int = 8):
    """Nearest hit of rays (P, 3) from one origin with (B, 7) boxes (x, y, z, w, l, h, yaw).

    Returns t (P,) (inf: no hit), box index (P,) (-1), face (P,) (0..5 = -x, +x, -y, +y, -z, +z
    of the box frame) and the number of rays that cross each box (B,) ignoring occlusion."""
    n_rays = len(dirs)
    best_t = np.full(n_rays, np.inf)
    best_box = np.full(n_rays, -1, dtype=np.int64)
    best_face = np.zeros(n_rays, dtype=np.int64)
    crossings = np.zeros(len(boxes), dtype=np.int64)
    for b0 in range(0, len(boxes), chunk):
        bx = boxes[b0:b0 + chunk]
        cos, sin = np.cos(bx[:, 6]), np.sin(bx[:, 6])
        rel = origin[None, :] - bx[:, :3]  # (Bc, 3)
        o_l = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], 1)
        d_l = np.stack([dirs[:, None, 0] * cos + dirs[:, None, 1] * sin,
                        -dirs[:, None, 0] * sin + dirs[:, None, 1] * cos,
                        np.broadcast_to(dirs[:, None, 2], (n_rays, len(bx)))], axis=-1)  # (P, Bc, 3)
        half = np.stack([bx[:, 4], bx[:, 3], bx[:, 5]], axis=1) / 2  # x: l, y: w, z: h
        d_safe = np.where(np.abs(d_l) < 1e-12, 1e-12, d_l)
        t1 = (-half - o_l) / d_safe
        t2 = (half - o_l) / d_safe
        t_near = np.minimum(t1, t2)
        t_min = t_near.max(axis=-1)
        t_max = np.maximum(t1, t2).min(axis=-1)
        hit = (t_max >= t_min) & (t_min > 0)  # rays starting inside a box ignore it
        crossings[b0:b0 + chunk] = hit.sum(axis=0)
        t_hit = np.where(hit, t_min, np.inf)
        k = t_hit.argmin(axis=1)
        t_k = t_hit[np.arange(n_rays), k]
        better = t_k < best_t
        axis = t_near[np.arange(n_rays), k].argmax(axis=-1)
        positive = d_l[np.arange(n_rays), k, axis] < 0  # ray going -axis hits the + face
        best_t = np.where(better, t_k, best_t)
        best_box = np.where(better, b0 + k, best_box)
        best_face = np.where(better, 2 * axis + positive, best_face)
    return best_t, best_box, best_face, crossings


def face_normals(boxes: np.ndarray, box_idx: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Global unit normals (P, 3) of the hit faces."""
    yaw = boxes[box_idx, 6]
    axis, sign = face // 2, np.where(face % 2 == 1, 1.0, -1.0)
    local = np.zeros((len(face), 3))
    local[np.arange(len(face)), axis] = sign
    cos, sin = np.cos(yaw), np.sin(yaw)
    return np.stack([cos * local[:, 0] - sin * local[:, 1], sin * local[:, 0] + cos * local[:, 1],
                     local[:, 2]], axis=1)


def _slab(o_rel, d, half):
    """Slab test of rays d (N, K, 3) from origins o_rel (N, 1, 3) against boxes half-sizes (N, 1, 3)
    all in box frames: hit parameter (N, K) (inf: miss) and hit axis/sign face (N, K)."""
    d_safe = np.where(np.abs(d) < 1e-12, 1e-12, d)
    t1 = (-half - o_rel) / d_safe
    t2 = (half - o_rel) / d_safe
    t_near = np.minimum(t1, t2)
    t_min = t_near.max(axis=-1)
    t_max = np.maximum(t1, t2).min(axis=-1)
    hit = (t_max >= t_min) & (t_min > 0)
    axis = t_near.argmax(axis=-1)
    positive = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0] < 0
    return np.where(hit, t_min, np.inf), 2 * axis + positive


def cast_boxes_grid(origin: np.ndarray, dirs: np.ndarray, grid: tuple, boxes: np.ndarray,
                    bounds: np.ndarray, tile: tuple = (16, 16), pairs_per_chunk: int = 256):
    """Like `cast_boxes` for rays on a (rows, cols) grid, testing each box only against the tiles
    that its grid bounds (B, 4: r0, r1, c0, c1, inclusive) overlap (tiles x boxes, vectorised).

    Returns t (P,), box index (P,), face (P,), crossing rays per box (B,)."""
    rows, cols = grid
    tr, tc = tile
    n_rays = rows * cols
    best_t = np.full(n_rays, np.inf)
    best_box = np.full(n_rays, -1, dtype=np.int64)
    best_face = np.zeros(n_rays, dtype=np.int64)
    crossings = np.zeros(len(boxes), dtype=np.int64)
    if len(boxes) == 0:
        return best_t, best_box, best_face, crossings
    n_tr, n_tc = -(-rows // tr), -(-cols // tc)
    # ray indices of every tile (n_tiles, tr*tc), clipped at the border (mask marks duplicates)
    rr = np.arange(n_tr)[:, None, None, None] * tr + np.arange(tr)[None, None, :, None]
    cc = np.arange(n_tc)[None, :, None, None] * tc + np.arange(tc)[None, None, None, :]
    valid = ((rr < rows) & (cc < cols)).reshape(n_tr * n_tc, tr * tc)
    tile_rays = (np.minimum(rr, rows - 1) * cols + np.minimum(cc, cols - 1)).reshape(n_tr * n_tc, tr * tc)
    t0r, t1r = bounds[:, 0] // tr, bounds[:, 1] // tr
    t0c, t1c = bounds[:, 2] // tc, bounds[:, 3] // tc
    n_r, n_c = t1r - t0r + 1, t1c - t0c + 1
    counts = np.where((n_r > 0) & (n_c > 0), n_r * n_c, 0)
    pair_box = np.repeat(np.arange(len(boxes)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    pair_tile = (t0r[pair_box] + local // n_c[pair_box]) * n_tc + t0c[pair_box] + local % n_c[pair_box]
    cos, sin = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rel = origin[None, :] - boxes[:, :3]
    o_l = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], 1)
    half = np.stack([boxes[:, 4], boxes[:, 3], boxes[:, 5]], axis=1) / 2
    all_t, all_ray, all_box, all_face = [], [], [], []
    for p0 in range(0, len(pair_box), pairs_per_chunk):
        pb, pt = pair_box[p0:p0 + pairs_per_chunk], pair_tile[p0:p0 + pairs_per_chunk]
        ray_idx = tile_rays[pt]  # (N, K)
        d = dirs[ray_idx]        # (N, K, 3)
        c, s = cos[pb][:, None], sin[pb][:, None]
        d_l = np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c, d[..., 2]], -1)
        t_hit, face = _slab(o_l[pb][:, None], d_l, half[pb][:, None])
        hit = np.isfinite(t_hit) & valid[pt]
        crossings += np.bincount(pb, weights=hit.sum(1), minlength=len(boxes)).astype(np.int64)
        all_t.append(t_hit[hit]), all_ray.append(ray_idx[hit])
        all_box.append(np.broadcast_to(pb[:, None], hit.shape)[hit]), all_face.append(face[hit])
    t_cat, ray_cat = np.concatenate(all_t), np.concatenate(all_ray)
    if len(t_cat):
        order = np.lexsort((t_cat, ray_cat))
        ray_sorted = ray_cat[order]
        first = np.r_[True, ray_sorted[1:] != ray_sorted[:-1]]
        win = order[first]
        best_t[ray_cat[win]] = t_cat[win]
        best_box[ray_cat[win]] = np.concatenate(all_box)[win]
        best_face[ray_cat[win]] = np.concatenate(all_face)[win]
    return best_t, best_box, best_face, crossings
