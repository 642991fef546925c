"""SemanticElevationMetric: the seed-000 Table II rows *in train* / *not in train*: frames, mIoU,
FWIoU (a confusion summed over the split) and max-ground MAE (m), each row a `BEVSemanticMetric`.
A frame's row comes from ``meta['in_train']`` (its environment had train trajectories)."""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from bevstack.registry import METRICS

from .semantic import BEVSemanticMetric, _np, elevation_abs_error

ROWS = {True: 'in', False: 'out'}


@METRICS.register_module()
class SemanticElevationMetric:
    """``process(batch, predictions)``: batch ``gt_sem`` (B, H, W), ``gt_elev`` (B, H, W) NaN = invalid,
    ``metas[i]['in_train']``; predictions ``sem_labels`` (H, W), ``elev`` (H, W).  ``median_baseline``:
    a per-cell train-median elevation (H, W) scored beside the model (``MAE_median_baseline``), or a
    split name (``'train'``) whose labels under ``label_dir`` (default: the dataset's own) the dataset
    reduces to that map (cached)."""

    def __init__(self, dataset=None, classes: Sequence[str] = (), num_classes: Optional[int] = None,
                 ignore_index: int = 255, prefix: str = 'semelev', median_baseline=None,
                 label_dir: Optional[str] = None):
        self.rows = {r: BEVSemanticMetric(classes=classes, num_classes=num_classes, ignore_index=ignore_index)
                     for r in ROWS.values()}
        self.prefix = prefix
        if isinstance(median_baseline, str):
            if not hasattr(dataset, 'median_elevation'):
                raise ValueError(f'SemanticElevationMetric: median_baseline={median_baseline!r} needs a dataset '
                                 f'with median_elevation() (RobotBEVDataset); got {type(dataset).__name__}. '
                                 'Pass the (H, W) map itself or median_baseline=None')
            median_baseline = dataset.median_elevation(median_baseline, label_dir)
        self.baseline = None if median_baseline is None else np.asarray(median_baseline, np.float64)
        self.reset()

    def reset(self) -> None:
        for row in self.rows.values():
            row.reset()
        self.frames = dict.fromkeys(ROWS.values(), 0)
        self.base = {r: [0.0, 0] for r in ROWS.values()}

    def process(self, batch: dict, predictions) -> None:
        metas = batch.get('metas') or [{} for _ in predictions]
        for i, pred in enumerate(predictions):
            if 'in_train' not in metas[i]:
                raise KeyError(f"SemanticElevationMetric: metas[{i}] has no 'in_train' (sample "
                               f"{metas[i].get('sample_token')}); the robot dataset sets it from the environment split")
            row = ROWS[bool(metas[i]['in_train'])]
            gt_elev = _np(batch['gt_elev'][i])
            self.rows[row].add(_np(pred['sem_labels']), _np(batch['gt_sem'][i]), _np(pred['elev']), gt_elev)
            self.frames[row] += 1
            if self.baseline is not None:
                s, c = elevation_abs_error(self.baseline, gt_elev)
                self.base[row][0] += s
                self.base[row][1] += c

    def compute(self) -> Dict[str, float]:
        out = {}
        for row, metric in self.rows.items():
            part = metric.compute()
            out[f'{self.prefix}/frames_{row}'] = float(self.frames[row])
            if not self.frames[row]:
                continue
            out[f'{self.prefix}/mIoU_{row}'] = part.get('sem/mIoU', float('nan'))
            out[f'{self.prefix}/FWIoU_{row}'] = part.get('sem/FWIoU', float('nan'))
            out[f'{self.prefix}/MAE_{row}'] = part.get('sem/elevation_MAE', float('nan'))
            if self.baseline is not None and self.base[row][1]:
                out[f'{self.prefix}/MAE_median_baseline_{row}'] = self.base[row][0] / self.base[row][1]
        return out
