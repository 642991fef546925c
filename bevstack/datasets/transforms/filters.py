"""Object filters: keep boxes inside a range, of chosen classes, or with enough points.

Every per-object key (boxes, labels, trajectories, tokens, ...) is filtered together.
"""
from __future__ import annotations

from typing import Any, Dict, Optional, Sequence

import numpy as np

from bevstack.constants import DETECTION_CLASSES
from bevstack.registry import TRANSFORMS

# Keys holding one entry per GT object, filtered together by every filter.
OBJECT_KEYS = ('gt_boxes', 'gt_labels', 'gt_attrs', 'gt_names', 'instance_tokens',
               'num_lidar_pts', 'num_radar_pts', 'valid_flag', 'velocity_valid', 'gt_traj',
               'gt_traj_mask', 'gt_past', 'gt_past_mask')


def select_objects(results: Dict[str, Any], keep: np.ndarray) -> Dict[str, Any]:
    """Index every per-object key of ``results`` with the boolean/int array ``keep``."""
    for key in OBJECT_KEYS:
        if key in results:
            results[key] = np.asarray(results[key])[keep]
    return results


def check_classes(classes: Sequence[str], where: str) -> tuple:
    """Validate class names against constants.DETECTION_CLASSES; list the valid ones if not."""
    classes = tuple(classes)
    unknown = [c for c in classes if c not in DETECTION_CLASSES]
    if unknown:
        raise ValueError(f'{where}: unknown class(es) {unknown}; valid classes are '
                         f'{list(DETECTION_CLASSES)}')
    return classes


@TRANSFORMS.register_module()
class ObjectRangeFilter:
    """Keep boxes whose centre lies in ``box_range`` = (x_min, y_min, x_max, y_max) or the
    6-value (x_min, y_min, z_min, x_max, y_max, z_max), ego frame after BEV augmentation."""

    def __init__(self, box_range: Sequence[float] = (-51.2, -51.2, 51.2, 51.2)):
        box_range = tuple(float(v) for v in box_range)
        if len(box_range) not in (4, 6):
            raise ValueError(f'ObjectRangeFilter: box_range needs 4 or 6 values, got {box_range}')
        half = len(box_range) // 2
        self.low, self.high = np.array(box_range[:half]), np.array(box_range[half:])

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        centres = np.asarray(results['gt_boxes'])[:, :len(self.low)]
        keep = np.all((centres >= self.low) & (centres < self.high), axis=1)
        return select_objects(results, keep)


@TRANSFORMS.register_module()
class ObjectClassFilter:
    """Keep boxes whose label is one of ``classes`` (default: the dataset's ``classes``);
    boxes of non-detection categories (label -1) are always dropped."""

    def __init__(self, classes: Optional[Sequence[str]] = None):
        self.classes = None if classes is None else check_classes(classes, 'ObjectClassFilter')

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        classes = self.classes or tuple(results.get('classes', DETECTION_CLASSES))
        wanted = np.array([DETECTION_CLASSES.index(c) for c in classes], dtype=np.int64)
        keep = np.isin(np.asarray(results['gt_labels'], dtype=np.int64), wanted)
        return select_objects(results, keep)


@TRANSFORMS.register_module()
class ObjectValidFilter:
    """Keep boxes with at least ``min_points`` lidar + radar points (the ``valid_flag`` rule
    of mmdet3d's nuScenes training)."""

    def __init__(self, min_points: int = 1):
        self.min_points = int(min_points)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        points = np.asarray(results['num_lidar_pts']) + np.asarray(results['num_radar_pts'])
        return select_objects(results, points >= self.min_points)
