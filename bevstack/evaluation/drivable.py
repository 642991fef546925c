"""DrivableSegMetric: the seed's Table II (IoU road, mean P / R / F1) from a confusion summed over
the split, with and without the depth-based rejection, overall and per scene subset.

Per class c: IoU = TP / (TP + FP + FN), P = TP / (TP + FP), R = TP / (TP + FN), F1 = 2PR / (P + R).
``merge=True`` scores road as road U semi-road (the seed groups classes into "road").
mP / mR / mF1 average the road and semi-road values (the seed does not say how it averages;
docs/drivable.md). ``*_image_mean`` keys average the per-image road IoU instead.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import numpy as np

from bevstack.registry import METRICS

from .semantic import _np, confusion_matrix

ROAD, SEMI_ROAD = 1, 2
VARIANTS = {'': 'seg_labels', '_rejection': 'seg_labels_rejected'}


def class_scores(conf: np.ndarray, cls: Sequence[int]) -> Dict[str, float]:
    """IoU, P, R, F1 of the union of classes ``cls`` from a (C, C) confusion (rows GT); NaN if undefined."""
    cls = list(cls)
    tp = float(conf[np.ix_(cls, cls)].sum())
    gt, pred = float(conf[cls].sum()), float(conf[:, cls].sum())
    fp, fn = pred - tp, gt - tp

    def div(a, b):
        return a / b if b > 0 else float('nan')
    p, r = div(tp, tp + fp), div(tp, tp + fn)
    return dict(IoU=div(tp, tp + fp + fn), P=p, R=r, F1=div(2 * p * r, p + r) if p == p and r == r else float('nan'))


@METRICS.register_module()
class DrivableSegMetric:
    """Reads ``batch['gt_seg'] (B, H, W)`` and ``pred['seg_labels']`` (and ``seg_labels_rejected``
    when the model rejects); ``batch['metas'][i]['subset']`` groups the scores by subset."""

    def __init__(self, dataset=None, classes: Sequence[str] = ('background', 'road', 'semi_road'),
                 merge: bool = False, ignore_index: int = 255, prefix: str = 'drivable',
                 subsets: Sequence[str] = ('nondrivable', 'flat')):
        self.classes, self.merge = tuple(classes), merge
        self.ignore_index, self.prefix, self.subsets = ignore_index, prefix, tuple(subsets)
        self.reset()

    def reset(self) -> None:
        n = len(self.classes)
        scopes = ('',) + tuple(f'_{s}' for s in self.subsets)
        self.conf = {(v, s): np.zeros((n, n), np.int64) for v in VARIANTS for s in scopes}
        self.image_iou: Dict[str, List[float]] = {v: [] for v in VARIANTS}

    @property
    def road(self) -> tuple:
        return (ROAD, SEMI_ROAD) if self.merge else (ROAD,)

    def add(self, pred: np.ndarray, gt: np.ndarray, subset: Optional[str] = None, variant: str = '') -> None:
        pred, gt = np.asarray(pred), np.asarray(gt)
        if pred.shape != gt.shape:
            raise ValueError(f'DrivableSegMetric: prediction {pred.shape} and label {gt.shape} shapes differ')
        conf = confusion_matrix(pred, gt, len(self.classes), self.ignore_index)
        self.conf[(variant, '')] += conf
        if subset in self.subsets:
            self.conf[(variant, f'_{subset}')] += conf
        iou = class_scores(conf, self.road)['IoU']
        if iou == iou:
            self.image_iou[variant].append(iou)

    def process(self, batch: dict, predictions) -> None:
        metas = batch.get('metas') or [{} for _ in predictions]
        for i, pred in enumerate(predictions):
            gt = _np(batch['gt_seg'][i])
            for variant, key in VARIANTS.items():
                if key in pred:
                    self.add(_np(pred[key]), gt, metas[i].get('subset'), variant)

    def compute(self) -> Dict[str, float]:
        out: Dict[str, float] = {}
        p = self.prefix
        for (variant, scope), conf in self.conf.items():
            if not conf.sum():
                continue
            road = class_scores(conf, self.road)
            out[f'{p}/IoU_road{scope}{variant}'] = road['IoU']
            if scope:
                continue
            semi = class_scores(conf, (SEMI_ROAD,))
            for k in ('P', 'R', 'F1'):
                out[f'{p}/{k}_road{variant}'] = road[k]
                out[f'{p}/{k}_semi_road{variant}'] = semi[k]
                out[f'{p}/m{k}{variant}'] = float(np.nanmean([road[k], semi[k]]))
            out[f'{p}/IoU_semi_road{variant}'] = semi['IoU']
            out[f'{p}/mIoU{variant}'] = float(np.nanmean([road['IoU'], semi['IoU']]))
            if self.image_iou[variant]:
                out[f'{p}/IoU_road_image_mean{variant}'] = float(np.mean(self.image_iou[variant]))
        return out

    def format_table(self, results: Dict[str, float]) -> str:
        """The seed's Table II (IoU road, mP, mR, mF1; percent) without and with rejection."""
        p = self.prefix
        if f'{p}/IoU_road' not in results:
            return ''
        head = f'{"drivable (seed Table II)":28s} {"IoU(road)":>9s} {"mP":>7s} {"mR":>7s} {"mF1":>7s}'
        scopes = [''] + [f'_{s}' for s in self.subsets]
        head += ''.join(f' {"IoU" + s:>16s}' for s in scopes[1:])
        lines = [head]
        for variant, name in (('', 'without rejection'), ('_rejection', 'with rejection')):
            if f'{p}/IoU_road{variant}' not in results:
                continue
            vals = [results.get(f'{p}/{k}{variant}', float('nan')) for k in ('IoU_road', 'mP', 'mR', 'mF1')]
            row = f'{name:28s} {100 * vals[0]:9.2f}' + ''.join(f' {100 * v:7.2f}' for v in vals[1:])
            row += ''.join(f' {100 * results.get(f"{p}/IoU_road{s}{variant}", float("nan")):16.2f}'
                           for s in scopes[1:])
            lines.append(row)
        return '\n'.join(lines)
