"""LiDAR augmentations of the IndoorBEV pipeline (run before RasterizeFootprints): range-dependent point
dropout, point jitter and per-object rigid BEV perturbation that moves an object's box, points and footprint
rings together and refuses moves that make boxes overlap. The global flip / rotation / scale of points, boxes
and rings is ``GlobalRotScaleFlipBEV`` (bev_aug.py). Random draws use numpy's global RNG, which the engine
seeds per (seed, epoch, sample)."""
from __future__ import annotations

from typing import Any, Dict, Optional, Sequence

import numpy as np

from bevstack.geometry import box_corners, points_in_boxes
from bevstack.registry import TRANSFORMS


@TRANSFORMS.register_module()
class RangeDropout:
    """With probability ``prob`` draw a rate d ~ U(0, max_rate) and drop each point with probability
    d * min(r / ref_range, 1) (r its BEV range): far returns thin out as on a sparse compact sensor (ours)."""

    def __init__(self, max_rate: float = 0.5, ref_range: float = 5.0, prob: float = 0.5):
        if not 0 <= max_rate <= 1 or ref_range <= 0:
            raise ValueError(f'RangeDropout max_rate={max_rate} must lie in [0, 1] and ref_range={ref_range} be > 0')
        self.max_rate, self.ref_range, self.prob = max_rate, ref_range, prob

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        if np.random.rand() >= self.prob:
            return results
        pts = results['points']
        rate = np.random.uniform(0, self.max_rate) * np.minimum(np.hypot(pts[:, 0], pts[:, 1]) / self.ref_range, 1)
        results['points'] = pts[np.random.rand(len(pts)) >= rate]
        return results

    def __repr__(self) -> str:
        return f'RangeDropout(max_rate={self.max_rate}, ref_range={self.ref_range}, prob={self.prob})'


@TRANSFORMS.register_module()
class PointJitter:
    """Gaussian noise of ``sigma`` metres on x, y, z of every point, clipped at +-``clip``."""

    def __init__(self, sigma: float = 0.01, clip: float = 0.05):
        self.sigma, self.clip = sigma, clip

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        pts = np.array(results['points'], copy=True)
        pts[:, :3] += np.clip(np.random.normal(0, self.sigma, (len(pts), 3)), -self.clip, self.clip)
        results['points'] = pts
        return results

    def __repr__(self) -> str:
        return f'PointJitter(sigma={self.sigma}, clip={self.clip})'


def bev_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(Ga, Gb) bool: the rotated BEV rectangles of boxes a and b intersect (separating-axis test)."""
    ca, cb = box_corners(a)[:, :4, :2], box_corners(b)[:, :4, :2]
    def axes(boxes):
        c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
        return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1)  # (G, 2, 2)
    ax = np.concatenate([np.broadcast_to(axes(a)[:, None], (len(a), len(b), 2, 2)),
                         np.broadcast_to(axes(b)[None], (len(a), len(b), 2, 2))], 2)  # (Ga, Gb, 4, 2)
    pa = np.einsum('ikc,ijac->ijak', ca, ax)
    pb = np.einsum('jkc,ijac->ijak', cb, ax)
    return ((pa.max(-1) >= pb.min(-1)) & (pb.max(-1) >= pa.min(-1))).all(-1)


def grow_boxes(boxes: np.ndarray, margin: float, height: bool = False) -> np.ndarray:
    """(N, >=7) boxes -> a float64 copy grown by ``margin`` on every side in BEV (and at top and bottom with
    ``height``)."""
    out = np.array(boxes, np.float64, copy=True).reshape(len(boxes), -1)
    out[:, 3:5 + int(height)] += 2 * margin
    return out


def _rigid(xy: np.ndarray, centre: np.ndarray, yaw: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Rotate (M, 2) points by yaw (M,) about centre (M, 2), then shift (M, 2)."""
    c, s, rel = np.cos(yaw), np.sin(yaw), xy - centre
    return np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], 1) + centre + shift


@TRANSFORMS.register_module()
class ObjectPerturb:
    """Each object of ``labels`` (class indices; None = all) is, with probability ``prob``, shifted by
    N(0, ``translation_std``) in x, y and turned by U(``rot_range``) about its centre: its box, the points
    inside its box grown by ``margin`` (its surface points that the range noise put just outside) and its
    footprint rings move together. A move is refused when the object's box (grown by ``margin``) already
    overlaps another or would overlap any other box, old or moved (after SECOND's per-object noise), so that
    ring holds no other box."""

    def __init__(self, translation_std: Sequence[float] = (0.1, 0.1), rot_range: Sequence[float] = (-0.3, 0.3),
                 prob: float = 0.5, labels: Optional[Sequence[int]] = None, margin: float = 0.02):
        self.translation_std, self.rot_range = tuple(translation_std), tuple(rot_range)
        self.prob, self.margin = prob, margin
        self.labels = None if labels is None else tuple(int(v) for v in labels)

    def _accepted(self, boxes: np.ndarray, moved: np.ndarray, want: np.ndarray) -> np.ndarray:
        old, new = grow_boxes(boxes, self.margin), grow_boxes(moved, self.margin)
        others = ~np.eye(len(boxes), dtype=bool)
        clash = ((bev_overlap(new, new) | bev_overlap(new, old) | bev_overlap(old, old)) & others).any(1)
        return want & ~clash

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        boxes = np.asarray(results['gt_boxes'], np.float64)
        g = len(boxes)
        want = np.random.rand(g) < self.prob
        if self.labels is not None:
            want &= np.isin(results['gt_labels'], self.labels)
        shift = np.random.normal(0, 1, (g, 2)) * self.translation_std
        yaw = np.random.uniform(*self.rot_range, g)
        if not want.any():
            return results
        moved = boxes.copy()
        moved[:, :2] += shift
        moved[:, 6] += yaw
        ok = self._accepted(boxes, moved, want)
        shift[~ok], yaw[~ok] = 0, 0
        results['gt_boxes'] = np.where(ok[:, None], moved, boxes)
        pts = np.array(results['points'], copy=True)
        moving = np.nonzero(ok)[0]  # only the moved boxes' points move: test those boxes alone (~4x fewer)
        if len(moving):
            inside = points_in_boxes(pts[:, :3].astype(np.float64), grow_boxes(boxes[moving], self.margin, height=True))
            sel = inside.any(1)
            owner = moving[inside.argmax(1)[sel]]
            pts[sel, :2] = _rigid(pts[sel, :2], boxes[owner, :2], yaw[owner], shift[owner])
        results['points'] = pts
        if 'gt_polygons' in results:
            results['gt_polygons'] = [
                [_rigid(r, boxes[i, :2], np.full(len(r), yaw[i]), shift[i]) for r in poly] if ok[i] else poly
                for i, poly in enumerate(results['gt_polygons'])]
        results['objects_perturbed'] = int(ok.sum())
        return results

    def __repr__(self) -> str:
        return (f'ObjectPerturb(translation_std={self.translation_std}, rot_range={self.rot_range}, '
                f'prob={self.prob}, labels={self.labels}, margin={self.margin})')
