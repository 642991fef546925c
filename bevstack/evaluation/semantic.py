"""Semantic / elevation BEV metrics: mIoU, frequency-weighted IoU, elevation MAE over valid cells.

As reported in Table II of "Semantic and Elevation BEV Predictions for Robotic Perception"
(shared/seeds/000): IoU_c = TP / (TP + FP + FN) from a confusion matrix summed over the split;
mIoU averages the classes that occur (non-empty union); FWIoU = sum_c (GT cells of c / all GT
cells) * IoU_c; elevation MAE = mean |pred - gt| over valid cells of every sample.
"""
from __future__ import annotations

import warnings
from typing import Dict, Optional, Sequence

import numpy as np

from bevstack.registry import METRICS


def confusion_matrix(pred: np.ndarray, gt: np.ndarray, n_classes: int,
                     ignore_index: Optional[int] = 255) -> np.ndarray:
    """(C, C) counts, rows = GT class, columns = predicted class; ignore_index cells skipped."""
    pred, gt = np.asarray(pred).ravel(), np.asarray(gt).ravel()
    keep = (gt >= 0) & (gt < n_classes) if ignore_index is None else \
        (gt != ignore_index) & (gt >= 0) & (gt < n_classes)
    if ((pred[keep] < 0) | (pred[keep] >= n_classes)).any():
        raise ValueError(f'predicted labels must be in [0, {n_classes})')
    idx = gt[keep].astype(np.int64) * n_classes + pred[keep].astype(np.int64)
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def iou_scores(conf: np.ndarray) -> Dict[str, np.ndarray]:
    """Per-class IoU (NaN where a class has empty union), mIoU and FWIoU from a confusion matrix."""
    tp = np.diag(conf).astype(np.float64)
    gt_count = conf.sum(1).astype(np.float64)
    union = gt_count + conf.sum(0) - tp
    with np.errstate(invalid='ignore', divide='ignore'):
        iou = np.where(union > 0, tp / union, np.nan)
    freq = gt_count / max(gt_count.sum(), 1)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        miou = float(np.nanmean(iou))
    fwiou = float(np.nansum(freq * iou))
    return {'iou': iou, 'mIoU': miou, 'FWIoU': fwiou}


def elevation_abs_error(pred: np.ndarray, gt: np.ndarray, valid: Optional[np.ndarray] = None):
    """(sum |pred - gt| over valid cells, number of valid cells)."""
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    valid = np.isfinite(gt) if valid is None else (np.asarray(valid, bool) & np.isfinite(gt))
    return float(np.abs(pred - gt)[valid].sum()), int(valid.sum())


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, 'detach') else np.asarray(x)


@METRICS.register_module()
class BEVSemanticMetric:
    """mIoU / FWIoU of BEV class labels and elevation MAE, accumulated over a split.

    ``process`` reads ``batch['gt_sem'] (B, H, W)`` int labels (``ignore_index`` = unlabelled) and
    ``pred['sem_labels'] (H, W)`` (or ``pred['sem_logits'] (C, H, W)``, argmax taken); with
    elevation, ``batch['gt_elev'] (B, H, W)``, optional ``batch['gt_elev_mask']`` and
    ``pred['elev'] (H, W)`` in metres.
    """

    def __init__(self, dataset=None, classes: Sequence[str] = (), num_classes: Optional[int] = None,
                 ignore_index: int = 255, prefix: str = 'sem'):
        self.classes = tuple(classes) or tuple(f'class{i}' for i in range(num_classes or 0))
        if not self.classes:
            raise ValueError('BEVSemanticMetric needs classes= or num_classes=')
        self.ignore_index, self.prefix = ignore_index, prefix
        self.reset()

    def reset(self) -> None:
        n = len(self.classes)
        self.conf = np.zeros((n, n), np.int64)
        self.abs_sum, self.abs_count = 0.0, 0

    def add(self, sem_pred=None, sem_gt=None, elev_pred=None, elev_gt=None, elev_valid=None):
        if sem_gt is not None:
            self.conf += confusion_matrix(sem_pred, sem_gt, len(self.classes), self.ignore_index)
        if elev_gt is not None:
            s, c = elevation_abs_error(elev_pred, elev_gt, elev_valid)
            self.abs_sum += s
            self.abs_count += c

    def process(self, batch: dict, predictions) -> None:
        for i, pred in enumerate(predictions):
            sem = pred.get('sem_labels')
            if sem is None and 'sem_logits' in pred:
                sem = _np(pred['sem_logits']).argmax(0)
            self.add(None if sem is None else _np(sem),
                     _np(batch['gt_sem'][i]) if sem is not None else None,
                     _np(pred['elev']) if 'elev' in pred else None,
                     _np(batch['gt_elev'][i]) if 'elev' in pred else None,
                     _np(batch['gt_elev_mask'][i]) if 'elev' in pred and 'gt_elev_mask' in batch else None)

    def compute(self) -> Dict[str, float]:
        out = {}
        if self.conf.sum():
            s = iou_scores(self.conf)
            out.update({f'{self.prefix}/IoU/{c}': float(v) for c, v in zip(self.classes, s['iou'])})
            out[f'{self.prefix}/mIoU'], out[f'{self.prefix}/FWIoU'] = s['mIoU'], s['FWIoU']
        if self.abs_count:
            out[f'{self.prefix}/elevation_MAE'] = self.abs_sum / self.abs_count
        return out
