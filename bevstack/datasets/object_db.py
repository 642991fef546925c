"""The GT object database of ``ObjectInsert`` (GT sampling, after SECOND / mmdet3d's ``create_gt_database``):
per object of the training scans the points inside its box, its box, class name, footprint rings and where it
came from, all in its source scan's LiDAR frame, in one ``.npz`` (no pickle: ``allow_pickle=False``).

Arrays (O objects, P points, R rings, V ring vertices): ``points`` (P, C) float32 and ``point_offsets``
(O + 1,); ``boxes`` (O, 9) float64; ``names`` (O,) str; ``instance_tokens`` / ``sample_tokens`` (O,) str;
``rings`` (V, 2) float64, ``ring_offsets`` (R + 1,), ``ring_owner`` (R,) the object of each ring;
``use_dims`` (C,) the scan columns the points keep (LoadLidarPoints' ``use_dims``).
Build it with ``python tools/create_data.py gt_database --root R`` (bevstack/datasets/create_object_db.py).
"""
from __future__ import annotations

import os
from typing import Dict, List, Sequence

import numpy as np

from bevstack.geometry import BOX_DIM

from .errors import DataError

KEYS = ('points', 'point_offsets', 'boxes', 'names', 'instance_tokens', 'sample_tokens', 'rings', 'ring_offsets',
        'ring_owner', 'use_dims')
DEFAULT_DB = 'indoor_gt_database_{split}.npz'  # beside the tables' version folder: <root>/<version>/


class ObjectDatabase:
    """The arrays of one database file (see the module docstring), with ``select`` for the pasted objects."""

    def __init__(self, arrays: Dict[str, np.ndarray], path: str = '<memory>'):
        missing = [k for k in KEYS if k not in arrays]
        if missing:
            raise DataError(f'object database {path} lacks the arrays {missing}: rebuild it with `python '
                            'tools/create_data.py gt_database --root ROOT`')
        self.path = path
        self.points = np.asarray(arrays['points'], np.float32)
        self.point_offsets = np.asarray(arrays['point_offsets'], np.int64)
        self.boxes = np.asarray(arrays['boxes'], np.float64).reshape(-1, BOX_DIM)
        self.names = np.asarray(arrays['names']).astype(str)
        self.instance_tokens = np.asarray(arrays['instance_tokens']).astype(str)
        self.sample_tokens = np.asarray(arrays['sample_tokens']).astype(str)
        self.rings = np.asarray(arrays['rings'], np.float64).reshape(-1, 2)
        self.ring_offsets = np.asarray(arrays['ring_offsets'], np.int64)
        self.ring_owner = np.asarray(arrays['ring_owner'], np.int64)
        self.use_dims = tuple(int(d) for d in np.asarray(arrays['use_dims']).ravel())
        o = len(self.boxes)
        if not (len(self.point_offsets) == o + 1 == len(self.names) + 1 and self.point_offsets[-1] == len(self.points)
                and len(self.ring_offsets) == len(self.ring_owner) + 1 and self.ring_offsets[-1] == len(self.rings)):
            raise DataError(f'object database {path}: inconsistent array lengths ({o} boxes, {len(self.names)} names, '
                            f'{len(self.point_offsets)} point offsets for {len(self.points)} points); rebuild it')

    def __len__(self) -> int:
        return len(self.boxes)

    @property
    def num_points(self) -> np.ndarray:
        return np.diff(self.point_offsets)

    def save(self, path: str) -> str:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        np.savez(path, **{k: (np.asarray(getattr(self, k), dtype=str) if k in ('names', 'instance_tokens',
                                                                                 'sample_tokens')
                              else np.asarray(getattr(self, k))) for k in KEYS})
        return path

    @classmethod
    def load(cls, path: str) -> 'ObjectDatabase':
        if not os.path.isfile(path):
            raise DataError(f'object database {path} does not exist: build it with `python tools/create_data.py '
                            'gt_database --root ROOT [--version V --split S]` (from the training split only)')
        with np.load(path, allow_pickle=False) as f:
            return cls({k: f[k] for k in f.files}, path)

    def gather(self, index: np.ndarray):
        """Points (sum n_i, C), the object each point belongs to (position in ``index``), and per object its
        rings (a list of lists of (K, 2) arrays), for the objects ``index`` (M,); no loop over points."""
        index = np.asarray(index, np.int64)
        counts = self.num_points[index]
        starts = np.repeat(self.point_offsets[index] - np.cumsum(counts) + counts, counts)
        rows = starts + np.arange(counts.sum())
        owner = np.repeat(np.arange(len(index)), counts)
        rings: List[list] = [[] for _ in index]
        pos = {int(o): i for i, o in enumerate(index)}
        for r in np.nonzero(np.isin(self.ring_owner, index))[0]:  # a few rings per pasted object
            rings[pos[int(self.ring_owner[r])]].append(self.rings[self.ring_offsets[r]:self.ring_offsets[r + 1]])
        return self.points[rows], owner, rings


def pack(objects: Sequence[dict], use_dims: Sequence[int], n_cols: int) -> ObjectDatabase:
    """An ``ObjectDatabase`` from per-object dicts (points, box, name, instance_token, sample_token, rings)."""
    pts = [np.asarray(o['points'], np.float32).reshape(-1, n_cols) for o in objects]
    rings = [np.asarray(r, np.float64).reshape(-1, 2) for o in objects for r in o['rings']]
    arrays = dict(
        points=np.concatenate(pts) if pts else np.zeros((0, n_cols), np.float32),
        point_offsets=np.cumsum([0] + [len(p) for p in pts]),
        boxes=np.asarray([o['box'] for o in objects], np.float64).reshape(-1, BOX_DIM),
        names=np.asarray([o['name'] for o in objects], dtype=str),
        instance_tokens=np.asarray([o['instance_token'] for o in objects], dtype=str),
        sample_tokens=np.asarray([o['sample_token'] for o in objects], dtype=str),
        rings=np.concatenate(rings) if rings else np.zeros((0, 2)),
        ring_offsets=np.cumsum([0] + [len(r) for r in rings]),
        ring_owner=np.asarray([i for i, o in enumerate(objects) for _ in o['rings']], np.int64),
        use_dims=np.asarray(use_dims, np.int64))
    return ObjectDatabase(arrays)
