"""Panoptic quality of BEV segments (cocodataset/panopticapi `panopticapi/evaluation.py`): a predicted
and a GT segment match iff same class and IoU > 0.5 (unique by construction for non-overlapping
predictions); VOID cells leave the union; an unmatched prediction over half VOID is not an FP.
PQ_c = sum IoU_TP / (TP + FP/2 + FN/2), SQ_c = sum IoU_TP / TP, RQ_c = TP / (TP + FP/2 + FN/2)."""
from __future__ import annotations

from typing import Optional

import numpy as np

from .mask_ap import flat_masks


def segments_from_panoptic(panoptic: np.ndarray, n_segments: int) -> np.ndarray:
    """Boolean masks (n_segments, H, W) of a panoptic map of segment indices (-1 = none)."""
    panoptic = np.asarray(panoptic)
    return panoptic[None] == np.arange(n_segments).reshape(-1, 1, 1)


class PanopticAccumulator:
    """Per-class TP / FP / FN counts and IoU sums over a split."""

    def __init__(self, n_classes: int):
        self.n_classes = n_classes
        self.tp, self.fp, self.fn = (np.zeros(n_classes, np.int64) for _ in range(3))
        self.iou_sum = np.zeros(n_classes)
        self.matches = []  # (pred index, gt index) per added sample

    def add(self, pred_masks, pred_labels, gt_masks, gt_labels, void: Optional[np.ndarray] = None) -> None:
        """pred_masks (P, H, W) non-overlapping, gt_masks (G, H, W); void (H, W) bool or None."""
        pm, gm = flat_masks(pred_masks), flat_masks(gt_masks)
        pl, gl = np.asarray(pred_labels, np.int64), np.asarray(gt_labels, np.int64)
        area_p, area_g = pm.sum(1).astype(np.float64), gm.sum(1).astype(np.float64)
        inter = pm.astype(np.float64) @ gm.T.astype(np.float64)
        void_p = (pm & np.asarray(void, bool).reshape(1, pm.shape[1])).sum(1) if void is not None else np.zeros(len(pm))
        union = area_p[:, None] + area_g[None] - inter - void_p[:, None]
        with np.errstate(invalid='ignore', divide='ignore'):
            iou = np.where(union > 0, inter / union, 0.0)
        ok = (iou > 0.5) & (pl[:, None] == gl[None])
        p_idx, g_idx = np.nonzero(ok)
        self.matches.append((p_idx, g_idx))
        np.add.at(self.tp, pl[p_idx], 1)
        np.add.at(self.iou_sum, pl[p_idx], iou[p_idx, g_idx])
        fn = np.ones(len(gl), bool)
        fn[g_idx] = False
        np.add.at(self.fn, gl[fn], 1)
        fp = np.ones(len(pl), bool)
        fp[p_idx] = False
        with np.errstate(invalid='ignore', divide='ignore'):
            fp &= ~(void_p / np.maximum(area_p, 1) > 0.5)
        np.add.at(self.fp, pl[fp], 1)

    def compute(self) -> dict:
        """Per class PQ, SQ, RQ (NaN where TP + FP + FN = 0) and their means over the other classes."""
        denom = self.tp + 0.5 * self.fp + 0.5 * self.fn
        present = denom > 0
        with np.errstate(invalid='ignore', divide='ignore'):
            pq = np.where(present, self.iou_sum / denom, np.nan)
            sq = np.where(present, np.where(self.tp > 0, self.iou_sum / np.maximum(self.tp, 1), 0.0), np.nan)
            rq = np.where(present, self.tp / denom, np.nan)
        mean = (lambda v: float(np.nanmean(v)) if present.any() else float('nan'))
        return {'PQ_class': pq, 'SQ_class': sq, 'RQ_class': rq, 'PQ': mean(pq), 'SQ': mean(sq), 'RQ': mean(rq)}
