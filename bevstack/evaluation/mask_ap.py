"""Mask AP of BEV instance masks, the COCO way (cocodataset/cocoapi `cocoeval.py`, segm, area 'all'):
per class and sample the top `max_dets` by score, greedy match in score order to the unmatched GT of
highest IoU >= tau, precision made monotone, sampled at 101 recall points; mean over classes with GT."""
from __future__ import annotations

from typing import Sequence

import numpy as np

RECALL_POINTS = np.linspace(0.0, 1.0, 101)


def flat_masks(masks) -> np.ndarray:
    """(K, H, W) -> (K, H * W) bool (K may be 0)."""
    m = np.asarray(masks, bool)
    return m.reshape(m.shape[0], int(np.prod(m.shape[1:])))


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """IoU (P, G) of boolean masks pred (P, H, W) and gt (G, H, W) (0 where the union is empty)."""
    p, g = flat_masks(pred).astype(np.float64), flat_masks(gt).astype(np.float64)
    inter = p @ g.T
    union = p.sum(1)[:, None] + g.sum(1)[None] - inter
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(union > 0, inter / union, 0.0)


def match_by_score(iou: np.ndarray, tau: float) -> np.ndarray:
    """Per prediction (rows in score order) whether it matches a GT: each takes the unmatched GT of
    highest IoU >= tau (ties: the later GT, as cocoeval)."""
    n_pred, n_gt = iou.shape
    matched = np.zeros(n_pred, bool)
    taken = np.zeros(n_gt, bool)
    thr = min(tau, 1 - 1e-10)
    for d in range(n_pred):  # sequential by nature: each match removes a GT (rows <= max_dets)
        cand = np.where(~taken & (iou[d] >= thr), iou[d], -1.0)
        if n_gt and cand.max() >= thr:
            g = n_gt - 1 - int(np.argmax(cand[::-1]))
            taken[g], matched[d] = True, True
    return matched


def precision_at_recalls(tp_sorted: np.ndarray, n_gt: int) -> np.ndarray:
    """COCO's 101-point interpolated precision of detections already sorted by score."""
    tp = np.cumsum(tp_sorted, dtype=np.float64)
    fp = np.cumsum(~tp_sorted, dtype=np.float64)
    rc = tp / n_gt
    pr = tp / (tp + fp + np.spacing(1))  # as cocoeval
    q = np.zeros(len(RECALL_POINTS))
    if len(pr):
        pr = np.maximum.accumulate(pr[::-1])[::-1]
        idx = np.searchsorted(rc, RECALL_POINTS, side='left')
        q[idx < len(pr)] = pr[idx[idx < len(pr)]]
    return q


class MaskAPAccumulator:
    """Accumulates per-sample matches for several IoU thresholds; `compute` gives AP per class."""

    def __init__(self, n_classes: int, thresholds: Sequence[float] = (0.5, 0.75), max_dets: int = 100):
        self.n_classes, self.thresholds, self.max_dets = n_classes, tuple(thresholds), max_dets
        self.scores = [[] for _ in range(n_classes)]
        self.tps = {t: [[] for _ in range(n_classes)] for t in self.thresholds}
        self.n_gt = np.zeros(n_classes, np.int64)

    def add(self, masks, labels, scores, gt_masks, gt_labels) -> None:
        masks, labels, scores = np.asarray(masks, bool), np.asarray(labels), np.asarray(scores, np.float64)
        gt_masks, gt_labels = np.asarray(gt_masks, bool), np.asarray(gt_labels)
        for c in np.union1d(labels, gt_labels).astype(np.int64):
            p = np.nonzero(labels == c)[0]
            p = p[np.argsort(-scores[p], kind='mergesort')][:self.max_dets]
            g = np.nonzero(gt_labels == c)[0]
            self.n_gt[c] += len(g)
            iou = mask_iou(masks[p], gt_masks[g]) if len(p) and len(g) else np.zeros((len(p), len(g)))
            self.scores[c].append(scores[p])
            for t in self.thresholds:
                self.tps[t][c].append(match_by_score(iou, t))

    def compute(self) -> dict:
        """{tau: (AP per class (NaN without GT), mean over classes with GT)}."""
        out = {}
        for t in self.thresholds:
            ap = np.full(self.n_classes, np.nan)
            for c in np.nonzero(self.n_gt)[0]:
                s = np.concatenate(self.scores[c]) if self.scores[c] else np.zeros(0)
                tp = np.concatenate(self.tps[t][c]) if self.tps[t][c] else np.zeros(0, bool)
                order = np.argsort(-s, kind='mergesort')
                ap[c] = precision_at_recalls(tp[order], int(self.n_gt[c])).mean()
            out[t] = (ap, float(np.nanmean(ap)) if np.isfinite(ap).any() else float('nan'))
        return out
