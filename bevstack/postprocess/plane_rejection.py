"""DepthPlaneRejection: the seed's Algorithm 1 (shared/seeds/002, Sec. III-B).

Back-project the road and semi-road pixels with the depth map, fit the dominant plane with
RANSAC (3-point hypotheses scored in batches; early stop once N = log(1 - p) / log(1 - w^3)
hypotheses are drawn, w the best inlier fraction so far; Fischler & Bolles 1981), refit it by
least squares (SVD) on the inliers, and relabel as background every drivable pixel farther than
``h_threshold`` (+ ``h_per_metre`` x depth, 0 in the seed) from it. Too few points or no plane leave the labels unchanged.
"""
from __future__ import annotations

import math
from typing import Dict, Optional

import numpy as np

from bevstack.registry import POSTPROCESSORS

from .stereo import back_project, check_intrinsic, valid_depth

BACKGROUND, ROAD, SEMI_ROAD = 0, 1, 2


def svd_plane(points: np.ndarray):
    """Least-squares plane (unit normal n, offset d with n.x + d = 0) and its 2nd singular value
    relative to the 1st (0 for collinear points)."""
    centre = points.mean(0)
    _, s, vt = np.linalg.svd(points - centre, full_matrices=False)
    n = vt[2]
    return n, -float(n @ centre), float(s[1] / max(s[0], 1e-12))


def _hypotheses(points: np.ndarray, rng, count: int):
    """``count`` random 3-point planes: unit normals (K, 3), offsets (K,), non-degenerate mask."""
    idx = rng.integers(0, len(points), size=(count, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    scale = np.maximum(np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - a, axis=1), 1e-12)
    ok = norm > 1e-6 * scale  # the three points span a plane
    n = n / np.maximum(norm, 1e-12)[:, None]
    return n, -(n * a).sum(1), ok


def fit_plane_ransac(points: np.ndarray, d_threshold: float = 0.05, i_max: int = 200,
                     seed: int = 0, confidence: float = 0.99, batch: int = 32,
                     min_points: int = 3) -> Dict[str, object]:
    """RANSAC plane of (N, 3) points -> dict(found, normal, offset, inliers (N,) bool, iterations)."""
    points = np.asarray(points, np.float64)
    none = dict(found=False, normal=None, offset=None, inliers=np.zeros(len(points), bool), iterations=0)
    if len(points) < max(3, min_points):
        return none
    rng = np.random.default_rng(seed)
    best_count, best, done, needed = 0, None, 0, i_max
    while done < min(i_max, needed):
        k = min(batch, i_max - done)
        n, d, ok = _hypotheses(points, rng, k)
        done += k
        if not ok.any():
            continue
        n, d = n[ok], d[ok]
        counts = (np.abs(points @ n.T + d) <= d_threshold).sum(0)  # (K,) inliers per hypothesis
        j = int(counts.argmax())
        if counts[j] > best_count:
            best_count, best = int(counts[j]), (n[j], d[j])
            w = best_count / len(points)
            needed = done if w >= 1 else math.ceil(math.log(1 - confidence) / math.log(1 - w ** 3))
    if best is None or best_count < 3:
        return dict(none, iterations=done)
    inliers = np.abs(points @ best[0] + best[1]) <= d_threshold
    n, d, spread = svd_plane(points[inliers])
    if spread < 1e-6:  # the inliers are collinear: no plane
        return dict(none, iterations=done)
    if n[1] > 0:  # orient the normal up (camera y points down)
        n, d = -n, -d
    inliers = np.abs(points @ n + d) <= d_threshold
    return dict(found=True, normal=n, offset=d, inliers=inliers, iterations=done)


@POSTPROCESSORS.register_module()
class DepthPlaneRejection:
    """``__call__(labels (H, W), depth (H, W) m, intrinsic 3x3)`` -> dict(labels, plane_found,
    normal, offset, n_points, n_invalid_depth, n_rejected, iterations)."""

    def __init__(self, d_threshold: float = 0.05, n_points: int = 100, i_max: int = 200,
                 h_threshold: float = 0.1, pixel_stride: int = 4, seed: int = 0,
                 confidence: float = 0.99, max_fit_points: int = 4000,
                 drivable_classes=(ROAD, SEMI_ROAD), h_per_metre: float = 0.0):
        if d_threshold <= 0 or h_threshold <= 0 or pixel_stride < 1 or i_max < 1:
            raise ValueError(f'DepthPlaneRejection: d_threshold, h_threshold must be > 0 and pixel_stride, '
                             f'i_max >= 1; got {d_threshold}, {h_threshold}, {pixel_stride}, {i_max}')
        self.d_threshold, self.n_points, self.i_max = d_threshold, n_points, i_max
        self.h_threshold, self.pixel_stride, self.seed = h_threshold, pixel_stride, seed
        self.confidence, self.max_fit_points = confidence, max_fit_points
        self.drivable_classes = tuple(drivable_classes)
        self.h_per_metre = h_per_metre  # threshold slack per metre of depth (terrain relief, stereo noise)

    @staticmethod
    def _plane_distance(depth: np.ndarray, k: np.ndarray, fit: dict) -> np.ndarray:
        """(H, W) signed distance of every pixel's back-projected point: z (n . K^-1 [u, v, 1]) + d,
        the ray term separable in u and v (no point array built)."""
        n = fit['normal']
        h, w = depth.shape
        cols = n[0] * (np.arange(w) + 0.5 - k[0, 2]) / k[0, 0]
        rows = n[1] * (np.arange(h) + 0.5 - k[1, 2]) / k[1, 1] + n[2]
        with np.errstate(invalid='ignore'):
            return depth * (rows[:, None] + cols[None, :]) + fit['offset']

    def __call__(self, labels: np.ndarray, depth: np.ndarray, intrinsic,
                 sample: Optional[str] = None) -> Dict[str, object]:
        labels, depth = np.asarray(labels), np.asarray(depth, np.float64)
        if labels.shape != depth.shape:
            raise ValueError(f'DepthPlaneRejection: depth {depth.shape} and labels {labels.shape} differ in '
                             f'shape (sample {sample or "?"}); give the depth at the label resolution')
        k = check_intrinsic(intrinsic, 'DepthPlaneRejection')
        drivable = labels == self.drivable_classes[0]
        for cls in self.drivable_classes[1:]:
            drivable |= labels == cls
        n_invalid = int((drivable & ~valid_depth(depth)).sum())
        pts, _, _ = back_project(depth, k, drivable, self.pixel_stride)
        out = dict(labels=labels.copy(), plane_found=False, normal=None, offset=None,
                   n_points=len(pts), n_invalid_depth=n_invalid, n_rejected=0, iterations=0)
        if len(pts) < max(self.n_points, 3):
            return out
        if len(pts) > self.max_fit_points:  # a fixed, seeded subset keeps the cost bounded
            pts = pts[np.random.default_rng(self.seed).choice(len(pts), self.max_fit_points, replace=False)]
        fit = fit_plane_ransac(pts, self.d_threshold, self.i_max, self.seed, self.confidence)
        out['iterations'] = fit['iterations']
        if not fit['found']:
            return out
        far = drivable & valid_depth(depth) & (np.abs(self._plane_distance(depth, k, fit)) >
                                               self.h_threshold + self.h_per_metre * depth)
        out['labels'][far] = BACKGROUND
        out.update(plane_found=True, normal=fit['normal'], offset=fit['offset'], n_rejected=int(far.sum()))
        return out
