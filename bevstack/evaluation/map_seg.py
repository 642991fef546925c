"""``BEVMapSegMetric``: BEV map-segmentation IoU per class, summed over the whole split.

Two protocols (both always computed; ``protocol`` picks the one reported as ``map/IoU/<cls>``):

* ``'threshold'`` (BEVFusion-style binary IoU): class c is predicted where p_c >= threshold,
  independently per class; IoU_c = sum of intersections / sum of unions over every cell of
  every sample.  ``sweep=(0.35, 0.40, ...)`` adds the IoU at each threshold and the per-class
  maximum over them (``map/IoU_max/<cls>``, ``map/mIoU_max``) -- the threshold-swept protocol.
* ``'argmax'`` (HDMapNet / BEVerse): each cell takes one label, background if every p_c is
  below the threshold, else argmax_c p_c (first class on ties); GT stays multi-hot.

Probabilities are quantised to uint8 (round(255 p)) before thresholding so that predictions
saved by tools/test.py (uint8, see predictions_io.py) re-score to exactly the same numbers.
A class whose union is empty over the split gets NaN and is left out of the mean.
"""
from __future__ import annotations

import warnings
from typing import Dict, Sequence

import numpy as np

from bevstack.constants import MAP_CLASSES
from bevstack.registry import METRICS

PROTOCOLS = ('threshold', 'argmax')


def quantize_probs(probs) -> np.ndarray:
    """float probabilities in [0, 1] -> uint8 levels 0..255."""
    p = probs.detach().cpu().numpy() if hasattr(probs, 'detach') else np.asarray(probs)
    return np.rint(np.clip(p, 0.0, 1.0) * 255).astype(np.uint8)


def _levels(thresholds) -> np.ndarray:
    """Smallest uint8 level q with q / 255 >= t, per threshold."""
    t = np.asarray(thresholds, dtype=np.float64)
    q = np.ceil(t * 255 - 1e-9)
    q = np.where(q / 255 < t, q + 1, q)
    return q.astype(np.int64)


def binary_counts(q: np.ndarray, gt: np.ndarray, thresholds: Sequence[float]):
    """q, gt: (N_cls, H, W) uint8 levels and 0/1 -> intersections, unions (T, N_cls) int64."""
    gt = gt.astype(bool)
    pred = q[None] >= _levels(thresholds)[:, None, None, None]       # (T, N_cls, H, W)
    inter = (pred & gt[None]).sum(axis=(2, 3))
    union = (pred | gt[None]).sum(axis=(2, 3))
    return inter.astype(np.int64), union.astype(np.int64)


def argmax_counts(q: np.ndarray, gt: np.ndarray, threshold: float):
    """HDMapNet-style: one label per cell (background below threshold) vs multi-hot GT."""
    gt = gt.astype(bool)
    best = q.argmax(axis=0)                                          # (H, W)
    fg = q.max(axis=0) >= _levels([threshold])[0]
    pred = (best[None] == np.arange(q.shape[0])[:, None, None]) & fg[None]
    return (pred & gt).sum(axis=(1, 2)).astype(np.int64), (pred | gt).sum(axis=(1, 2)).astype(np.int64)


def iou_from_counts(inter: np.ndarray, union: np.ndarray) -> np.ndarray:
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(union > 0, inter / np.maximum(union, 1), np.nan)


def _nanmean(x) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        return float(np.nanmean(x))


@METRICS.register_module()
class BEVMapSegMetric:
    """IoU of divider / ped_crossing / boundary rasters over a split (see module docstring)."""

    def __init__(self, dataset=None, classes: Sequence[str] = MAP_CLASSES, threshold: float = 0.5,
                 protocol: str = 'threshold', sweep: Sequence[float] = (), prefix: str = 'map'):
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
        self.classes, self.threshold, self.protocol = tuple(classes), float(threshold), protocol
        self.sweep, self.prefix = tuple(float(t) for t in sweep), prefix
        self.reset()

    def reset(self) -> None:
        n_t = 1 + len(self.sweep)
        self.inter = np.zeros((n_t, len(self.classes)), np.int64)
        self.union = np.zeros((n_t, len(self.classes)), np.int64)
        self.inter_am = np.zeros(len(self.classes), np.int64)
        self.union_am = np.zeros(len(self.classes), np.int64)
        self.count = 0

    def add(self, q: np.ndarray, gt: np.ndarray) -> None:
        """Accumulate one sample: q (N_cls, H, W) uint8 levels, gt (N_cls, H, W) 0/1."""
        if q.shape != gt.shape or q.shape[0] != len(self.classes):
            raise ValueError(f'map prediction {q.shape} and GT {gt.shape} must both be '
                             f'({len(self.classes)}, H, W) for classes {self.classes}')
        i, u = binary_counts(q, gt, (self.threshold,) + self.sweep)
        self.inter += i
        self.union += u
        i, u = argmax_counts(q, gt, self.threshold)
        self.inter_am += i
        self.union_am += u
        self.count += 1

    def process(self, batch: dict, predictions) -> None:
        gts = batch['gt_map']
        for k, pred in enumerate(predictions):
            gt = gts[k]
            gt = gt.detach().cpu().numpy() if hasattr(gt, 'detach') else np.asarray(gt)
            probs = pred['map_probs']
            q = probs if getattr(probs, 'dtype', None) == np.uint8 else quantize_probs(probs)
            self.add(q, gt)

    def compute(self) -> Dict[str, float]:
        if self.count == 0:
            raise RuntimeError('BEVMapSegMetric.compute() before any process() call')
        p = self.prefix
        thr = iou_from_counts(self.inter, self.union)                # (T, N_cls)
        am = iou_from_counts(self.inter_am, self.union_am)
        main, other = (thr[0], am) if self.protocol == 'threshold' else (am, thr[0])
        other_name = 'argmax' if self.protocol == 'threshold' else 'threshold'
        out = {f'{p}/IoU/{c}': float(v) for c, v in zip(self.classes, main)}
        out[f'{p}/mIoU'] = _nanmean(main)
        out.update({f'{p}/{other_name}/IoU/{c}': float(v) for c, v in zip(self.classes, other)})
        out[f'{p}/{other_name}/mIoU'] = _nanmean(other)
        if self.sweep:
            for t, row in zip(self.sweep, thr[1:]):
                out.update({f'{p}/IoU@{t:.2f}/{c}': float(v) for c, v in zip(self.classes, row)})
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', RuntimeWarning)
                best = np.nanmax(thr[1:], axis=0)
            out.update({f'{p}/IoU_max/{c}': float(v) for c, v in zip(self.classes, best)})
            out[f'{p}/mIoU_max'] = _nanmean(best)
        return out
