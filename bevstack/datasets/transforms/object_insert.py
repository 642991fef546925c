"""ObjectInsert: GT sampling (SECOND, Yan et al. 2018; mmdet3d ``ObjectSample``) for the IndoorBEV pipeline.

Objects of other training scans (``bevstack/datasets/object_db.py``) are pasted into a scan at the pose they
had in their own scan's LiDAR frame (so they face the sensor as when recorded): per class up to K sampled
objects, refused when their box (grown by ``margin``) overlaps a box of the scan or an earlier accepted
candidate (vectorised separating-axis test), or covers the sensor. The scan's points inside an accepted box
are removed, the object's points, box, label, token and footprint rings added. Put it after LoadFootprints and
before the global / per-object augmentations and RasterizeFootprints (they then move and rasterise the pasted
objects like the scan's own).
"""
from __future__ import annotations

import os
from typing import Any, Dict, Mapping, Sequence

import numpy as np

from bevstack.geometry import points_in_boxes
from bevstack.registry import TRANSFORMS

from ..errors import DataError
from ..object_db import ObjectDatabase
from .lidar_aug import bev_overlap, grow_boxes


def accept_candidates(cand: np.ndarray, existing: np.ndarray, margin: float) -> np.ndarray:
    """(M,) bool: candidate boxes to paste. A candidate is refused when its grown box overlaps an existing box,
    covers the BEV origin (the sensor), or overlaps an earlier candidate that is itself free of the existing
    boxes (a conservative greedy order: the accepted set never overlaps, no loop over boxes)."""
    m = len(cand)
    if m == 0:
        return np.zeros(0, bool)
    grown = grow_boxes(cand, margin)
    free = ~bev_overlap(grown, grow_boxes(existing, margin)).any(1) if len(existing) else np.ones(m, bool)
    at_sensor = np.c_[np.zeros((m, 2)), grown[:, 2]]  # the origin at each box's own height
    free &= ~points_in_boxes(at_sensor, grown)[np.arange(m), np.arange(m)]
    earlier = np.tril(bev_overlap(grown, grown), -1)  # [i, j]: i clashes with j < i
    return free & ~(earlier & free[None, :]).any(1)


@TRANSFORMS.register_module()
class ObjectInsert:
    """Paste ``sample_groups`` ({class name: K}) objects from the database ``db_path`` (relative to the sample's
    ``data_root`` unless absolute; build it with ``tools/create_data.py gt_database``). ``classes`` are the
    dataset's class names (label i = classes[i]); objects with fewer than ``min_points`` points, from the same
    scan or of an instance already in the scan are never drawn. ``prob``: chance to paste into a scan at all."""

    def __init__(self, classes: Sequence[str], sample_groups: Mapping[str, int],
                 db_path: str = 'v1.0-mini/indoor_gt_database_mini_train.npz', min_points: int = 5,
                 margin: float = 0.05, prob: float = 1.0):
        self.classes = tuple(classes)
        unknown = [c for c in sample_groups if c not in self.classes]
        if unknown:
            raise ValueError(f'ObjectInsert sample_groups names {unknown}, which are not in classes {self.classes}')
        if any(int(k) < 0 for k in sample_groups.values()):
            raise ValueError(f'ObjectInsert sample_groups {dict(sample_groups)}: counts must be >= 0')
        self.sample_groups = {str(c): int(k) for c, k in sample_groups.items()}
        self.db_path, self.min_points, self.margin, self.prob = db_path, int(min_points), float(margin), float(prob)
        self._dbs: Dict[str, ObjectDatabase] = {}

    def database(self, data_root: str = '') -> ObjectDatabase:
        path = self.db_path if os.path.isabs(self.db_path) else os.path.join(data_root, self.db_path)
        if path not in self._dbs:
            self._dbs[path] = ObjectDatabase.load(path)
        return self._dbs[path]

    def _draw(self, db: ObjectDatabase, results: Dict[str, Any]) -> np.ndarray:
        usable = (db.num_points >= self.min_points) & (db.sample_tokens != str(results.get('token', '')))
        usable &= ~np.isin(db.instance_tokens, np.asarray(results.get('instance_tokens', []), dtype=str))
        picks = []
        for name, k in self.sample_groups.items():  # one draw per class (a handful of classes)
            pool = np.nonzero(usable & (db.names == name))[0]
            if k and len(pool):
                picks.append(np.random.choice(pool, min(k, len(pool)), replace=False))
        return np.concatenate(picks) if picks else np.zeros(0, np.int64)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        results['objects_inserted'] = 0
        if np.random.rand() >= self.prob:
            return results
        db = self.database(results.get('data_root', ''))
        pts = np.asarray(results['points'])
        if pts.shape[1] != len(db.use_dims):
            raise DataError(f'ObjectInsert: database {db.path} holds points with the scan columns {db.use_dims} '
                            f'but the scan has {pts.shape[1]} columns; rebuild it with the LoadLidarPoints use_dims '
                            'of this pipeline (tools/create_data.py gt_database --use-dims ...)')
        cand = self._draw(db, results)
        boxes = np.asarray(results['gt_boxes'], np.float64)
        ok = accept_candidates(db.boxes[cand], boxes, self.margin)
        cand = cand[ok]
        if not len(cand):
            return results
        new_boxes = db.boxes[cand]
        new_pts, _, new_rings = db.gather(cand)
        covered = points_in_boxes(pts[:, :3].astype(np.float64), new_boxes).any(1)
        results['points'] = np.concatenate([pts[~covered], new_pts.astype(pts.dtype)])
        results['gt_boxes'] = np.concatenate([boxes, new_boxes])
        labels = np.nonzero(db.names[cand][:, None] == np.asarray(self.classes)[None])[1].astype(np.int64)
        results['gt_labels'] = np.concatenate([np.asarray(results['gt_labels'], np.int64), labels])
        results['instance_tokens'] = np.concatenate([np.asarray(results.get('instance_tokens', []), dtype=object),
                                                     db.instance_tokens[cand].astype(object)])
        if 'gt_polygons' in results:
            results['gt_polygons'] = list(results['gt_polygons']) + new_rings
        results['objects_inserted'] = len(cand)
        return results

    def __repr__(self) -> str:
        return (f'ObjectInsert(sample_groups={self.sample_groups}, db_path={self.db_path!r}, '
                f'min_points={self.min_points}, margin={self.margin}, prob={self.prob})')
