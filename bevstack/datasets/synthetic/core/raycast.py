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
    d_safe = np.where(np.abs(d) < 1e-12, np.asarray(1e-12, d.dtype), d)
    t1 = (-half - o_rel) / d_safe
    t2 = (half - o_rel) / d_safe
    t_near = np.minimum(t1, t2)
    t_min = t_near.max(axis=-1)
    t_max = np.maximum(t1, t2).min(axis=-1)
    hit = (t_max >= t_min) & (t_min > 0)
    axis = t_near.argmax(axis=-1)
    positive = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0] < 0
    return np.where(hit, t_min, np.inf), 2 * axis + positive


def _tile_layout(rows, cols, tr, tc):
    """Ray indices of every (tr x tc) tile of a (rows, cols) grid, clipped at the border, and a
    mask of the real (not duplicated) rays."""
    n_tr, n_tc = -(-rows // tr), -(-cols // tc)
    rr = np.arange(n_tr)[:, None, None, None] * tr + np.arange(tr)[None, None, :, None]
    cc = np.arange(n_tc)[None, :, None, None] * tc + np.arange(tc)[None, None, None, :]
    valid = ((rr < rows) & (cc < cols)).reshape(n_tr * n_tc, tr * tc)
    tile_rays = (np.minimum(rr, rows - 1) * cols + np.minimum(cc, cols - 1)).reshape(n_tr * n_tc, tr * tc)
    return tile_rays, valid, n_tc


def _pairs(bounds, tr, tc, n_tc):
    """(box, tile) pairs of every tile each box's inclusive grid bounds overlap."""
    t0r, t1r = bounds[:, 0] // tr, bounds[:, 1] // tr
    t0c, t1c = bounds[:, 2] // tc, bounds[:, 3] // tc
    n_r, n_c = t1r - t0r + 1, t1c - t0c + 1
    counts = np.where((n_r > 0) & (n_c > 0), n_r * n_c, 0)
    pair_box = np.repeat(np.arange(len(bounds)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    pair_tile = (t0r[pair_box] + local // n_c[pair_box]) * n_tc + t0c[pair_box] + local % n_c[pair_box]
    return pair_box, pair_tile


def cast_boxes_grid(origin: np.ndarray, dirs: np.ndarray, grid: tuple, boxes: np.ndarray,
                    bounds: np.ndarray, tile: tuple = (16, 16), pairs_per_chunk: int = 256,
                    n_exact: int | None = None, t_init: np.ndarray | None = None):
    """Like `cast_boxes` for rays on a (rows, cols) grid, testing each box only against the tiles
    that its grid bounds (B, 4: r0, r1, c0, c1, inclusive) overlap (tiles x boxes, vectorised).

    Boxes from index `n_exact` on (e.g. buildings) are cast near to far and skipped in tiles
    already covered by nearer hits (or by `t_init`, e.g. the ground); their crossing counts are
    then lower bounds.  Returns t (P,), box index (P,), face (P,), crossing rays per box (B,)."""
    rows, cols = grid
    tr, tc = tile
    n_exact = len(boxes) if n_exact is None else n_exact
    best_t = np.full(rows * cols, np.inf) if t_init is None else np.asarray(t_init, dtype=np.float64).copy()
    hit_t = np.full(rows * cols, np.inf)
    best_box = np.full(rows * cols, -1, dtype=np.int64)
    best_face = np.zeros(rows * cols, dtype=np.int64)
    crossings = np.zeros(len(boxes), dtype=np.int64)
    if len(boxes) == 0:
        return hit_t, best_box, best_face, crossings
    tile_rays, valid, n_tc = _tile_layout(rows, cols, tr, tc)
    pair_box, pair_tile = _pairs(bounds, tr, tc, n_tc)
    cos, sin = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rel = origin[None, :] - boxes[:, :3]
    o_l = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], 1)
    half = np.stack([boxes[:, 4], boxes[:, 3], boxes[:, 5]], axis=1) / 2
    near = np.maximum(np.linalg.norm(rel, axis=1) - np.linalg.norm(half, axis=1), 0.0)
    dir_len = np.linalg.norm(dirs, axis=1)[tile_rays].max(axis=1)  # (n_tiles,)
    # the slab tests run in float32 (box-local coordinates are small; 2x less memory traffic)
    dirs32, o_l, half = dirs.astype(np.float32), o_l.astype(np.float32), half.astype(np.float32)
    cos, sin = cos.astype(np.float32), sin.astype(np.float32)
    exact = pair_box < n_exact
    culled = np.nonzero(~exact)[0]
    order = np.r_[np.nonzero(exact)[0], culled[np.argsort(near[pair_box[culled]], kind='stable')]]
    pair_box, pair_tile, exact = pair_box[order], pair_tile[order], exact[order]
    for p0 in range(0, len(pair_box), pairs_per_chunk):
        pb, pt = pair_box[p0:p0 + pairs_per_chunk], pair_tile[p0:p0 + pairs_per_chunk]
        if not exact[p0]:  # z-cull: skip tiles whose every ray already hit something nearer
            tile_far = best_t[tile_rays[pt]].max(axis=1)
            keep = near[pb] / dir_len[pt] < tile_far
            pb, pt = pb[keep], pt[keep]
            if len(pb) == 0:
                continue
        ray_idx = tile_rays[pt]  # (N, K)
        d = dirs32[ray_idx]      # (N, K, 3)
        c, s = cos[pb][:, None], sin[pb][:, None]
        d_l = np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c, d[..., 2]], -1)
        t_hit, face = _slab(o_l[pb][:, None], d_l, half[pb][:, None])
        hit = np.isfinite(t_hit) & valid[pt]
        crossings += np.bincount(pb, weights=hit.sum(1), minlength=len(boxes)).astype(np.int64)
        t_c, ray_c = t_hit[hit], ray_idx[hit]
        order_c = np.lexsort((t_c, ray_c))
        ray_sorted = ray_c[order_c]
        win = order_c[np.r_[True, ray_sorted[1:] != ray_sorted[:-1]]] if len(ray_c) else order_c
        better = t_c[win] < hit_t[ray_c[win]]
        win = win[better]
        rays_w = ray_c[win]
        hit_t[rays_w] = t_c[win]
        best_t[rays_w] = np.minimum(best_t[rays_w], t_c[win])
        best_box[rays_w] = np.broadcast_to(pb[:, None], hit.shape)[hit][win]
        best_face[rays_w] = face[hit][win]
    return hit_t, best_box, best_face, crossings
