"""Build the GT object database of ``ObjectInsert`` from the training scans of an IndoorBEV root
(``python tools/create_data.py gt_database --root R``; after mmdet3d's ``create_gt_database``).

Per scan of the split: the points (LoadLidarPoints with the training pipeline's ``load_dim`` / ``use_dims``,
non-finite rows dropped), the boxes of the dataset record, and the footprint rings (``LoadFootprints``;
``footprint='box'``: the rotated box). Each object keeps the points inside its box, all in the scan's LiDAR
frame, so a pasted object is seen from the same side and range as when it was recorded. Only the training
split goes in: objects of the validation scans must never be pasted into training.
"""
from __future__ import annotations

import os
from typing import Optional, Sequence

import numpy as np

from bevstack.geometry import points_in_boxes

from .errors import DataError
from .indoor_dataset import indoor_records
from .object_db import DEFAULT_DB, ObjectDatabase, pack
from .synthetic.indoor.objects import INDOOR_CLASSES
from .transforms.footprint_raster import box_rings
from .transforms.lidar_loading import LoadFootprints, LoadLidarPoints


def default_db_path(root: str, version: str, split: str) -> str:
    return os.path.join(root, version, DEFAULT_DB.format(split=split))


def create_object_database(root: str, version: str = 'v1.0-mini', split: str = 'mini_train',
                           classes: Sequence[str] = INDOOR_CLASSES, load_dim: int = 5,
                           use_dims: Sequence[int] = (0, 1, 2, 3), footprint: str = 'polygon',
                           out: Optional[str] = None, progress: bool = True) -> str:
    """Write the database of ``split`` to ``out`` (default ``<root>/<version>/indoor_gt_database_<split>.npz``)
    and return its path. ``classes`` are the categories kept (the config's ``class_names``)."""
    if footprint not in ('polygon', 'box'):
        raise ValueError(f"create_object_database footprint={footprint!r}: valid values are 'polygon', 'box'")
    load = LoadLidarPoints(load_dim=load_dim, use_dims=use_dims)
    rings_of = LoadFootprints()
    objects = []
    records = indoor_records(root, version, split, tuple(classes))
    for k, rec in enumerate(records):  # one file read per scan
        res = load(dict(rec, data_root=root))
        pts, boxes = res['points'], rec['gt_boxes']
        polys = rings_of(res)['gt_polygons'] if footprint == 'polygon' else [[r] for r in box_rings(boxes)]
        inside = points_in_boxes(pts[:, :3].astype(np.float64), boxes)  # (N, G)
        obj, row = np.nonzero(inside.T)  # sorted by object
        bounds = np.searchsorted(obj, np.arange(len(boxes) + 1))
        for g in range(len(boxes)):
            objects.append(dict(points=pts[row[bounds[g]:bounds[g + 1]]], box=boxes[g],
                                name=classes[int(rec['gt_labels'][g])], instance_token=str(rec['instance_tokens'][g]),
                                sample_token=rec['token'], rings=polys[g]))
        if progress and (k + 1) % 50 == 0:
            print(f'  gt_database: {k + 1}/{len(records)} scans, {len(objects)} objects', flush=True)
    if not objects:
        raise DataError(f'split {split!r} of {root}/{version} has no object of the classes {list(classes)}: '
                        'nothing to put in the GT database')
    db = pack(objects, use_dims, len(tuple(use_dims)))
    path = db.save(out or default_db_path(root, version, split))
    if progress:
        names, counts = np.unique(db.names, return_counts=True)
        print(f'gt_database: {len(db)} objects from {len(records)} scans of {split} -> {path} '
              f'({", ".join(f"{n} {c}" for n, c in zip(names, counts))})')
    return path


__all__ = ['create_object_database', 'default_db_path', 'ObjectDatabase']
