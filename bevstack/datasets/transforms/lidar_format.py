"""FormatLidarSample: a LiDAR results dict -> tensors (points, gt_boxes, gt_labels, gt_masks) and ``meta``."""
from __future__ import annotations

from typing import Any, Dict

import numpy as np
import torch

from bevstack.geometry import BOX_DIM
from bevstack.registry import TRANSFORMS


def _tensor(arr, dtype, tail=()) -> torch.Tensor:
    arr = np.asarray(arr)
    if arr.size == 0:
        arr = arr.reshape((0,) + tuple(tail))
    return torch.as_tensor(np.ascontiguousarray(arr), dtype=dtype)


@TRANSFORMS.register_module()
class FormatLidarSample:
    """``points`` (N, C) float32, ``gt_boxes`` (G, 9) float32, ``gt_labels`` (G,) int64, ``gt_masks``
    (G, H, W) bool when rasterised; ``meta`` with the sample's identity, frames and the drop counts."""

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        pts = np.asarray(results['points'], np.float32)
        sample = dict(points=torch.from_numpy(np.ascontiguousarray(pts)))
        if 'gt_boxes' in results:
            sample['gt_boxes'] = _tensor(results['gt_boxes'], torch.float32, (BOX_DIM,))
            sample['gt_labels'] = _tensor(results['gt_labels'], torch.int64)
        if 'gt_masks' in results:
            sample['gt_masks'] = torch.from_numpy(np.ascontiguousarray(results['gt_masks'], dtype=bool))
        sample['meta'] = dict(
            sample_token=results['token'], scene_token=results.get('scene_token'),
            scene_name=results.get('scene_name'), timestamp=int(results.get('timestamp', 0)),
            sample_idx=results.get('sample_idx'), lidar_path=results.get('lidar_path'),
            lidar2global=np.asarray(results['lidar2global']).tolist(),
            bev_aug=np.asarray(results.get('bev_aug', np.eye(4))).tolist(),
            instance_tokens=[str(t) for t in results.get('instance_tokens', [])],
            points_dropped=dict(results.get('points_dropped', {})),
            footprints_dropped=int(results.get('footprints_dropped', 0)),
            objects_inserted=int(results.get('objects_inserted', 0)))
        return sample

    def __repr__(self) -> str:
        return 'FormatLidarSample()'
