"""The nuScenes detection protocol settings (``detection_cvpr_2019``) as a small frozen dataclass."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Tuple

from bevstack.constants import DETECTION_CLASSES

# Values of nuscenes/eval/detection/configs/detection_cvpr_2019.json (nuscenes-devkit 1.2.0).
CVPR_2019 = dict(
    class_range={'car': 50, 'truck': 50, 'bus': 50, 'trailer': 50, 'construction_vehicle': 50,
                 'pedestrian': 40, 'motorcycle': 40, 'bicycle': 40, 'traffic_cone': 30,
                 'barrier': 30},
    dist_ths=(0.5, 1.0, 2.0, 4.0), dist_th_tp=2.0, min_recall=0.1, min_precision=0.1,
    max_boxes_per_sample=500, mean_ap_weight=5)

# TP error names in the devkit's order (nuscenes/eval/detection/constants.py) and their short names.
TP_METRICS = ('trans_err', 'scale_err', 'orient_err', 'vel_err', 'attr_err')
TP_SHORT = {'trans_err': 'ATE', 'scale_err': 'ASE', 'orient_err': 'AOE', 'vel_err': 'AVE',
            'attr_err': 'AAE'}
# TP errors the protocol does not define for a class (devkit DetectionEval.evaluate): set to NaN.
UNDEFINED_TP = {'traffic_cone': ('attr_err', 'vel_err', 'orient_err'),
                'barrier': ('attr_err', 'vel_err')}
# Barrier orientation is only defined up to 180 degrees.
ORIENTATION_PERIOD_PI = ('barrier',)


@dataclass(frozen=True)
class DetectionProtocol:
    """Settings of one nuScenes detection protocol; defaults are ``detection_cvpr_2019``."""

    class_range: Dict[str, float] = field(default_factory=lambda: dict(CVPR_2019['class_range']))
    dist_ths: Tuple[float, ...] = CVPR_2019['dist_ths']
    dist_th_tp: float = CVPR_2019['dist_th_tp']
    min_recall: float = CVPR_2019['min_recall']
    min_precision: float = CVPR_2019['min_precision']
    max_boxes_per_sample: int = CVPR_2019['max_boxes_per_sample']
    mean_ap_weight: float = CVPR_2019['mean_ap_weight']
    class_names: Tuple[str, ...] = DETECTION_CLASSES

    def __post_init__(self):
        if set(self.class_range) != set(self.class_names):
            raise ValueError(f'class_range keys {sorted(self.class_range)} must be the detection '
                             f'classes {list(self.class_names)}')
        if self.dist_th_tp not in self.dist_ths:
            raise ValueError(f'dist_th_tp={self.dist_th_tp} must be one of dist_ths={self.dist_ths}')
        if not (0 <= self.min_precision < 1 and 0 <= self.min_recall <= 1):
            raise ValueError('min_precision must be in [0, 1) and min_recall in [0, 1]')

    @classmethod
    def from_devkit(cls, name: str = 'detection_cvpr_2019') -> 'DetectionProtocol':
        """Read a protocol from the installed nuscenes-devkit's config_factory."""
        from nuscenes.eval.common.config import config_factory
        cfg = config_factory(name)
        return cls(class_range=dict(cfg.class_range), dist_ths=tuple(cfg.dist_ths),
                   dist_th_tp=cfg.dist_th_tp, min_recall=cfg.min_recall,
                   min_precision=cfg.min_precision, max_boxes_per_sample=cfg.max_boxes_per_sample,
                   mean_ap_weight=cfg.mean_ap_weight)

    def serialize(self) -> dict:
        """The devkit's ``DetectionConfig.serialize()`` layout (for metrics_summary.json)."""
        return {'class_range': {c: self.class_range[c] for c in self.class_names},
                'dist_fcn': 'center_distance', 'dist_ths': list(self.dist_ths),
                'dist_th_tp': self.dist_th_tp, 'min_recall': self.min_recall,
                'min_precision': self.min_precision,
                'max_boxes_per_sample': self.max_boxes_per_sample,
                'mean_ap_weight': self.mean_ap_weight}
