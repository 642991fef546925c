"""Re-score saved predictions (tools/evaluate.py): detection, map IoU, motion -> one metrics dict."""
from __future__ import annotations

from typing import Dict, Optional, Sequence

from .map_seg import BEVMapSegMetric
from .motion import MotionMetric
from .nuscenes_eval import evaluate_submission


def rescore_det(results_path: str, source: dict, cache_dir: Optional[str] = None) -> Dict[str, float]:
    result, _, _ = evaluate_submission(results_path, source['data_root'], source['version'],
                                       source['eval_set'], cache_dir)
    return result.flat('det')


def rescore_map(saved, threshold: float = 0.5, protocol: str = 'threshold',
                sweep: Sequence[float] = ()) -> Dict[str, float]:
    classes, _, pred, gt = saved
    metric = BEVMapSegMetric(classes=classes, threshold=threshold, protocol=protocol, sweep=sweep)
    for q, g in zip(pred, gt):
        metric.add(q, g)
    return metric.compute()


def rescore_motion(saved, **kwargs) -> Dict[str, float]:
    """``kwargs`` go to MotionMetric (``map_root=`` enables the off-road rate)."""
    metric = MotionMetric(**kwargs)
    for gt, pred in saved:
        metric.add(gt, pred, gt.get('meta'))
    return metric.compute()
