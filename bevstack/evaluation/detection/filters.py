"""The protocol's box filters: class range on ego distance, zero-point GT, bikes in bike racks.

Same rules as the devkit's ``filter_eval_boxes`` (nuscenes/eval/common/loaders.py), vectorised.
"""
from __future__ import annotations

import numpy as np

from bevstack.constants import DETECTION_CLASSES
from bevstack.geometry import quat_to_matrix

from .boxes import DetBoxes, RackBoxes
from .protocol import DetectionProtocol

_CYCLES = np.array([DETECTION_CLASSES.index('bicycle'), DETECTION_CLASSES.index('motorcycle')])


def ego_distance(boxes: DetBoxes, ego_xyz: np.ndarray) -> np.ndarray:
    """(N,) x-y distance from each box to its sample's ego position (devkit ``ego_dist``)."""
    pose = ego_xyz[boxes.sample_idx]
    dx = boxes.translation[:, 0] - pose[:, 0]
    dy = boxes.translation[:, 1] - pose[:, 1]
    return np.sqrt(dx ** 2 + dy ** 2)


def range_mask(boxes: DetBoxes, ego_xyz: np.ndarray, protocol: DetectionProtocol) -> np.ndarray:
    """Keep boxes strictly closer than their class range."""
    limits = np.array([protocol.class_range[c] for c in DETECTION_CLASSES], dtype=np.float64)
    return ego_distance(boxes, ego_xyz) < limits[boxes.labels]


def points_in_racks(points: np.ndarray, sample_idx: np.ndarray, racks: RackBoxes) -> np.ndarray:
    """(N,) True where a 3-D point lies inside (bounds inclusive) a rack box of its sample."""
    inside = np.zeros(len(points), dtype=bool)
    if len(points) == 0 or len(racks.sample_idx) == 0:
        return inside
    order = np.argsort(racks.sample_idx, kind='stable')
    rs = racks.sample_idx[order]
    start = np.searchsorted(rs, sample_idx, 'left')
    count = np.searchsorted(rs, sample_idx, 'right') - start
    pt_idx = np.repeat(np.arange(len(points)), count)
    offs = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    rack_idx = order[np.repeat(start, count) + offs]
    if len(pt_idx) == 0:
        return inside
    rot = quat_to_matrix(racks.rotation[rack_idx])                         # (P, 3, 3)
    w, l, h = (racks.size[rack_idx, k] for k in range(3))
    # Reference corner (+l/2, +w/2, +h/2) and the three edges leaving it (devkit points_in_box).
    half = np.stack([l / 2, w / 2, h / 2], axis=-1)                       # (P, 3)
    p1 = np.einsum('pij,pj->pi', rot, half)
    edges = -2 * rot * half[:, None, :]                                    # columns: x, y, z edges
    v = points[pt_idx] - racks.translation[rack_idx] - p1                  # (P, 3)
    proj = np.einsum('pik,pi->pk', edges, v)                               # (P, 3)
    lens = np.einsum('pik,pik->pk', edges, edges)
    hit = np.all((proj >= 0) & (proj <= lens), axis=1)
    np.logical_or.at(inside, pt_idx[hit], True)
    return inside


def filter_mask(boxes: DetBoxes, ego_xyz: np.ndarray, racks: RackBoxes,
                protocol: DetectionProtocol) -> np.ndarray:
    """(N,) keep-mask after the range, zero-point and bike-rack filters, in the devkit's order."""
    keep = range_mask(boxes, ego_xyz, protocol) & (boxes.num_pts != 0)
    cyc = keep & np.isin(boxes.labels, _CYCLES)
    idx = np.flatnonzero(cyc)
    in_rack = points_in_racks(boxes.translation[idx], boxes.sample_idx[idx], racks)
    keep[idx[in_rack]] = False
    return keep
