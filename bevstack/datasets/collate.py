"""Batch contract samples: stack fixed-shape tensors, keep variable-length targets as lists."""
from __future__ import annotations

from typing import Any, Dict, List, Sequence

import torch

STACKED_KEYS = ('img', 'ego2img', 'gt_map', 'gt_depth', 'gt_sem', 'gt_elev', 'gt_min_ground', 'gt_ceiling',
                'lidar_bev')
LIST_KEYS = ('gt_boxes', 'gt_labels', 'gt_attrs', 'gt_traj', 'gt_traj_mask', 'gt_past',
             'gt_past_mask')


def collate(samples: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """List of samples -> batch (docs/architecture.md): ``img (B, N_cam, 3, H, W)``, ``ego2img
    (B, N_cam, 4, 4)``, ``gt_map (B, N_map, Hm, Wm)`` stacked; per-object keys as lists;
    ``metas`` the list of ``meta`` dicts.  Keys must be present in all samples or none."""
    if not samples:
        raise ValueError('collate: got an empty list of samples')
    batch: Dict[str, Any] = {}
    for key in STACKED_KEYS + LIST_KEYS:
        have = [key in s for s in samples]
        if not any(have):
            continue
        if not all(have):
            missing = [s['meta']['sample_token'] for s in samples if key not in s]
            raise KeyError(f"collate: key '{key}' is missing from samples {missing}; all "
                           f'samples of a batch must come from the same pipeline')
        values: List[torch.Tensor] = [s[key] for s in samples]
        if key in STACKED_KEYS:
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) != 1:
                raise ValueError(f"collate: '{key}' shapes differ across the batch: "
                                 f'{sorted(shapes)}; resize images / rasters to one size')
            batch[key] = torch.stack(values)
        else:
            batch[key] = values
    batch['metas'] = [s['meta'] for s in samples]
    return batch
