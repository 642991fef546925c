"""Precision/recall curves on the 101-point recall grid, TP errors, AP and TP scores.

Formulas of the devkit's ``accumulate``, ``calc_ap`` and ``calc_tp``
(nuscenes/eval/detection/algo.py) and ``cummean`` (nuscenes/eval/common/utils.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

from .boxes import DetBoxes
from .protocol import TP_METRICS

N_RECALL = 101  # recall grid 0, 0.01, ..., 1


@dataclass
class ClassCurve:
    """One class at one threshold: the devkit's DetectionMetricData arrays (length 101)."""

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    errors: Dict[str, np.ndarray]

    @staticmethod
    def no_predictions() -> 'ClassCurve':
        ones = {m: np.ones(N_RECALL) for m in TP_METRICS}
        return ClassCurve(np.linspace(0, 1, N_RECALL), np.zeros(N_RECALL), np.zeros(N_RECALL), ones)

    @property
    def max_recall_ind(self) -> int:
        nz = np.nonzero(self.confidence)[0]
        return int(nz[-1]) if len(nz) else 0

    def serialize(self) -> dict:
        out = {'recall': self.recall.tolist(), 'precision': self.precision.tolist(),
               'confidence': self.confidence.tolist()}
        out.update({m: self.errors[m].tolist() for m in TP_METRICS})
        return out


def cummean(x: np.ndarray) -> np.ndarray:
    """Running mean ignoring NaN; all-NaN input gives ones (the devkit's convention)."""
    nan = np.isnan(x)
    if nan.all():
        return np.ones(len(x))
    sums = np.nancumsum(x.astype(float))
    counts = np.cumsum(~nan)
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def angle_diff(gt_yaw: np.ndarray, pred_yaw: np.ndarray, period: np.ndarray) -> np.ndarray:
    """|smallest signed angle from pred to gt| with the given period (devkit ``yaw_diff``)."""
    diff = np.mod(gt_yaw - pred_yaw + period / 2, period) - period / 2
    diff = np.where(diff > np.pi, diff - 2 * np.pi, diff)
    return np.abs(diff)


def tp_errors(gt: DetBoxes, pred: DetBoxes, gt_idx: np.ndarray, pred_idx: np.ndarray,
              center_dist: np.ndarray, period: np.ndarray) -> Dict[str, np.ndarray]:
    """Per-match errors: ATE, ASE (1 - aligned IoU), AOE, AVE (NaN kept), AAE (NaN: no GT attr)."""
    g_size, p_size = gt.size[gt_idx], pred.size[pred_idx]
    low = np.minimum(g_size, p_size)
    inter = low[:, 0] * low[:, 1] * low[:, 2]   # = np.prod(axis=1), without its slow short-axis reduce
    union = g_size[:, 0] * g_size[:, 1] * g_size[:, 2] + p_size[:, 0] * p_size[:, 1] * p_size[:, 2] - inter
    dv = pred.velocity[pred_idx] - gt.velocity[gt_idx]
    g_attr = gt.attrs[gt_idx]
    attr_err = np.where(g_attr < 0, np.nan, (g_attr != pred.attrs[pred_idx]).astype(float))
    return {'trans_err': center_dist,
            'scale_err': 1 - inter / union,
            'orient_err': angle_diff(gt.yaw[gt_idx], pred.yaw[pred_idx], period),
            'vel_err': np.sqrt(dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1]),
            'attr_err': attr_err}


def class_curve(is_tp: np.ndarray, scores: np.ndarray, npos: int,
                errors: Optional[Dict[str, np.ndarray]]) -> ClassCurve:
    """Curve of one class from its predictions in processing order.

    ``is_tp``/``scores``: (P,) in the devkit's order; ``errors``: per-TP arrays in that order
    (None: skip the TP-error curves, e.g. at thresholds that only feed AP).
    """
    if npos == 0 or not is_tp.any():
        return ClassCurve.no_predictions()
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    grid = np.linspace(0, 1, N_RECALL)
    prec = np.interp(grid, rec, prec, right=0)
    conf = np.interp(grid, rec, scores, right=0)
    out = {}
    if errors is not None:
        tp_conf = scores[is_tp][::-1]
        for name in TP_METRICS:
            tmp = cummean(errors[name])
            out[name] = np.interp(conf[::-1], tp_conf, tmp[::-1])[::-1]
    else:
        out = {m: np.ones(N_RECALL) for m in TP_METRICS}
    return ClassCurve(grid, prec, conf, out)


def calc_ap(curve: ClassCurve, min_recall: float, min_precision: float) -> float:
    """AP over the recall grid above min_recall, precision clipped at min_precision."""
    if not (0 <= min_precision < 1 and 0 <= min_recall <= 1):
        raise ValueError(f'min_precision must be in [0, 1) and min_recall in [0, 1], got '
                         f'min_precision={min_precision}, min_recall={min_recall}')
    prec = curve.precision[round(100 * min_recall) + 1:] - min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(curve: ClassCurve, min_recall: float, metric: str) -> float:
    """Mean TP error from min_recall (excluded) to the maximum recall reached (included)."""
    first = round(100 * min_recall) + 1
    last = curve.max_recall_ind
    if last < first:
        return 1.0
    return float(np.mean(curve.errors[metric][first:last + 1]))
