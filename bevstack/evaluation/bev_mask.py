"""`BEVMaskMetric`: BEV footprint-mask metrics of a split (issue 26, section 4): mask AP@0.5 / 0.75
(COCO rules, `mask_ap.py`), per-class mIoU of the merged prediction, PQ / SQ / RQ (`panoptic.py`) and,
for the PQ true positives, centre, size and yaw errors of the boxes when both sides give them."""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from bevstack.registry import METRICS

from bevstack.datasets.transforms.footprint_raster import box_rings, rasterize_rings, supersample_factor

from .mask_ap import MaskAPAccumulator
from .panoptic import PanopticAccumulator, segments_from_panoptic


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, 'detach') else np.asarray(x)


def paint_by_score(masks: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Panoptic map (H, W) of segment indices (-1 none): each cell to its highest-scored covering mask."""
    masks = np.asarray(masks, bool)
    if not len(masks):
        return np.full(masks.shape[1:], -1, np.int64)
    key = np.where(masks, np.asarray(scores, np.float64).reshape(-1, 1, 1), -np.inf)
    best = key.argmax(0)
    return np.where(masks.any(0), best, -1)


def class_map(masks: np.ndarray, labels: np.ndarray, n_classes: int) -> np.ndarray:
    """Per-class union masks (n_classes, H, W) of instance masks (K, H, W) with labels (K,)."""
    masks = np.asarray(masks, bool)
    onehot = np.asarray(labels, np.int64)[:, None] == np.arange(n_classes)[None]
    return np.einsum('khw,kc->chw', masks.astype(np.int32), onehot.astype(np.int32)) > 0


def _nan_if_none(v: Optional[float]) -> float:
    return float('nan') if v is None else v


def _box_errors(pb: np.ndarray, gb: np.ndarray) -> np.ndarray:
    """(N, 3): BEV centre distance (m), 1 - IoU of the yaw-aligned sizes, |yaw difference| (rad, wrapped)."""
    centre = np.linalg.norm(pb[:, :2] - gb[:, :2], axis=1)
    inter = np.prod(np.minimum(pb[:, 3:6], gb[:, 3:6]), axis=1)
    size = 1 - inter / (np.prod(pb[:, 3:6], 1) + np.prod(gb[:, 3:6], 1) - inter)
    yaw = np.abs((pb[:, 6] - gb[:, 6] + np.pi) % (2 * np.pi) - np.pi)
    return np.stack([centre, size, yaw], 1)


@METRICS.register_module()
class BEVMaskMetric:
    """Mask AP / mIoU / PQ over a split of BEV cells.

    ``process(batch, predictions)``: per sample, ``pred['masks'] (K, H, W)`` bool, ``pred['labels'] (K,)``,
    ``pred['scores'] (K,)``, optional ``pred['panoptic'] (H, W)`` segment indices into K (-1 none; else
    painted by score) and ``pred['boxes'] (K, >=7)``; mask AP ranks ``pred['inst_masks']`` / ``inst_labels`` /
    ``inst_scores`` when given (the head's every-query instance set), else the masks; GT
    ``batch['gt_masks'][i] (G, H, W)``, ``batch['gt_labels'][i] (G,)``, optional ``batch['gt_void'][i] (H, W)``
    and ``batch['gt_boxes'][i]``.
    """

    per_class_table = True  # tools/test.py: format_table holds the per-class keys

    def __init__(self, dataset=None, classes: Sequence[str] = (), thresholds: Sequence[float] = (0.5, 0.75),
                 max_dets: int = 100, prefix: str = 'indoorbev', irregular: Sequence[str] = (),
                 point_cloud_range: Optional[Sequence[float]] = None, voxel_size: Optional[Sequence[float]] = None,
                 supersample: int = 1):
        self.classes = tuple(classes) or tuple(getattr(dataset, 'CLASSES', ()) or ())
        if not self.classes:
            raise ValueError('BEVMaskMetric needs classes= (or a dataset with CLASSES)')
        unknown = [c for c in irregular if c not in self.classes]
        if unknown:
            raise ValueError(f'BEVMaskMetric irregular={unknown} are not among the classes {self.classes}')
        self.thresholds, self.max_dets, self.prefix = tuple(thresholds), max_dets, prefix
        # irregular classes: mIoU of the masks and of the predicted boxes' footprints on the same grid
        self.irregular = tuple(irregular)
        # the box footprints rasterised by the GT's rule (RasterizeFootprints' supersample)
        supersample = supersample_factor(supersample, 'BEVMaskMetric')
        self.grid = None if point_cloud_range is None else (tuple(point_cloud_range), tuple(voxel_size), supersample)
        self.reset()

    def reset(self) -> None:
        n = len(self.classes)
        self.ap = MaskAPAccumulator(n, self.thresholds, self.max_dets)
        self.pq = PanopticAccumulator(n)
        self.inter, self.union = np.zeros(n), np.zeros(n)
        self.errors = [[] for _ in range(n)]
        self.box_inter, self.box_union = np.zeros(n), np.zeros(n)

    def add(self, masks, labels, scores, gt_masks, gt_labels, panoptic=None, void=None, boxes=None,
            gt_boxes=None, instances=None) -> None:
        """``instances``: optional (masks, labels, scores) that mask AP ranks instead of the segments."""
        n = len(self.classes)
        masks, labels, scores = np.asarray(masks, bool), np.asarray(labels, np.int64), np.asarray(scores, np.float64)
        gt_masks, gt_labels = np.asarray(gt_masks, bool), np.asarray(gt_labels, np.int64)
        ap_masks, ap_labels, ap_scores = (masks, labels, scores) if instances is None else (
            np.asarray(instances[0], bool), np.asarray(instances[1], np.int64), np.asarray(instances[2], np.float64))
        for name, lab in (('labels', labels), ('gt_labels', gt_labels), ('inst_labels', ap_labels)):
            if len(lab) and (lab.min() < 0 or lab.max() >= n):
                raise ValueError(f'BEVMaskMetric: {name} must index the {n} classes {self.classes}, got {np.unique(lab)}')
        self.ap.add(ap_masks, ap_labels, ap_scores, gt_masks, gt_labels)
        pan = paint_by_score(masks, scores) if panoptic is None else np.asarray(panoptic, np.int64)
        segs = segments_from_panoptic(pan, len(masks))
        keep = segs.any(axis=(1, 2))
        self.pq.add(segs[keep], labels[keep], gt_masks, gt_labels, void)
        pc, gc = class_map(segs, labels, n), class_map(gt_masks, gt_labels, n)
        if void is not None:
            pc, gc = pc & ~np.asarray(void, bool), gc & ~np.asarray(void, bool)
        self.inter += (pc & gc).reshape(n, -1).sum(1)
        self.union += (pc | gc).reshape(n, -1).sum(1)
        if boxes is not None and self.grid is not None:
            self._add_box_footprints(np.asarray(boxes, np.float64)[keep], labels[keep], gc, void)
        if boxes is not None and gt_boxes is not None:
            p_idx, g_idx = self.pq.matches[-1]
            p_idx = np.nonzero(keep)[0][p_idx]
            err = _box_errors(np.asarray(boxes, np.float64)[p_idx], np.asarray(gt_boxes, np.float64)[g_idx])
            for c, e in zip(gt_labels[g_idx], err):
                self.errors[c].append(e)

    def _add_box_footprints(self, boxes, labels, gc, void) -> None:
        """Class IoU terms of the kept predictions' rotated-box footprints (in place of their masks)."""
        n = len(self.classes)
        fp = rasterize_rings(box_rings(boxes), range(len(boxes)), len(boxes), *self.grid)
        if fp.shape[1:] != gc.shape[1:]:
            raise ValueError(f'BEVMaskMetric: point_cloud_range / voxel_size give a {fp.shape[1:]} grid, the masks '
                             f'are {gc.shape[1:]}; pass the model\'s range and cell size')
        pc = class_map(fp, labels, n) & (True if void is None else ~np.asarray(void, bool))
        self.box_inter += (pc & gc).reshape(n, -1).sum(1)
        self.box_union += (pc | gc).reshape(n, -1).sum(1)

    def process(self, batch: dict, predictions) -> None:
        for i, pred in enumerate(predictions):
            opt = {k: _np(batch[b][i]) for k, b in (('void', 'gt_void'), ('gt_boxes', 'gt_boxes')) if b in batch}
            inst = tuple(_np(pred[k]) for k in ('inst_masks', 'inst_labels', 'inst_scores')) \
                if 'inst_masks' in pred else None
            self.add(_np(pred['masks']), _np(pred['labels']), _np(pred['scores']), _np(batch['gt_masks'][i]),
                     _np(batch['gt_labels'][i]), panoptic=_np(pred['panoptic']) if 'panoptic' in pred else None,
                     boxes=_np(pred['boxes']) if 'boxes' in pred else None, instances=inst, **opt)

    def compute(self) -> Dict[str, float]:
        p, out = self.prefix, {}
        for t, (ap_class, ap) in self.ap.compute().items():
            key = f'AP{int(round(100 * t))}'
            out[f'{p}/{key}'] = ap
            out.update({f'{p}/{key}/{c}': float(v) for c, v in zip(self.classes, ap_class) if np.isfinite(v)})
        with np.errstate(invalid='ignore', divide='ignore'):
            iou = np.where(self.union > 0, self.inter / self.union, np.nan)
        out[f'{p}/mIoU'] = float(np.nanmean(iou)) if np.isfinite(iou).any() else float('nan')
        out.update({f'{p}/IoU/{c}': float(v) for c, v in zip(self.classes, iou) if np.isfinite(v)})
        pq = self.pq.compute()
        for k in ('PQ', 'SQ', 'RQ'):
            out[f'{p}/{k}'] = pq[k]
            out.update({f'{p}/{k}/{c}': float(v) for c, v in zip(self.classes, pq[f'{k}_class']) if np.isfinite(v)})
        if self.irregular:
            out[f'{p}/mIoU_irregular_mask'] = _nan_if_none(self.irregular_miou(self.irregular))
            if self.grid is not None:
                out[f'{p}/mIoU_irregular_boxfootprint'] = _nan_if_none(
                    self.irregular_miou(self.irregular, self.box_inter, self.box_union))
        errs = [e for per_class in self.errors for e in per_class]
        if errs:
            mean = np.mean(errs, axis=0)
            out[f'{p}/centre_err'], out[f'{p}/size_err'], out[f'{p}/yaw_err'] = (float(v) for v in mean)
        return out

    def format_table(self, results: Dict[str, float]) -> str:
        """Per class and overall: AP50, AP75, IoU, PQ, SQ, RQ (percent; '-' where a class has no figure)."""
        p, cols = self.prefix, ('AP50', 'AP75', 'IoU', 'PQ', 'SQ', 'RQ')
        if f'{p}/PQ' not in results:
            return ''
        fmt = lambda v: f'{100 * v:7.2f}' if v is not None and np.isfinite(v) else f'{"-":>7s}'  # noqa: E731
        lines = [f'{p + " (%)":14s}' + ''.join(f' {c:>7s}' for c in cols)]
        for c in self.classes:
            lines.append(f'{c:14s}' + ''.join(fmt(results.get(f'{p}/{k}/{c}')) for k in cols))
        overall = [results.get(f'{p}/{"mIoU" if k == "IoU" else k}') for k in cols]
        lines.append(f'{"mean":14s}' + ''.join(fmt(v) for v in overall))
        return '\n'.join(lines)

    def irregular_miou(self, names: Sequence[str], inter=None, union=None) -> Optional[float]:
        """Mean IoU over the named classes that occur (the issue's irregular-class figure); ``inter`` /
        ``union`` default to the masks' (the box footprints' are ``box_inter`` / ``box_union``)."""
        inter = self.inter if inter is None else inter
        union = self.union if union is None else union
        idx = [self.classes.index(n) for n in names if n in self.classes]
        sel = [i for i in idx if union[i] > 0]
        return float(np.mean(inter[sel] / union[sel])) if sel else None
