"""Small contract-shaped inputs for unit tests of user components (heads, encoders, metrics).

``dummy_batch`` follows docs/architecture.md ("A collated batch"): six outward-looking pinhole
cameras around the ego, random images, boxes inside ``box_range`` and their futures.
"""
from __future__ import annotations

from typing import Sequence, Tuple

import torch

from .constants import CAMERAS, DETECTION_CLASSES, MAP_CLASSES


def ring_ego2img(img_hw: Tuple[int, int], num_cams: int = len(CAMERAS)) -> torch.Tensor:
    """(num_cams, 4, 4) ego->image matrices of cameras 1.5 m up, evenly spaced in yaw, 90° FOV."""
    h, w = img_hw
    mats = torch.zeros(num_cams, 4, 4)
    for cam in range(num_cams):  # a handful of cameras: set-up code, not a hot path
        yaw = torch.tensor(2 * torch.pi * cam / num_cams)
        c, s = torch.cos(yaw), torch.sin(yaw)
        rot = torch.tensor([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])  # ego -> camera axes
        intrinsic = torch.tensor([[w / 2, 0, w / 2], [0, w / 2, h / 2], [0, 0, 1.0]])
        mats[cam, :3, :3] = intrinsic @ rot
        mats[cam, :3, 3] = intrinsic @ (rot @ torch.tensor([0.0, 0.0, -1.5]))
        mats[cam, 3, 3] = 1
    return mats


def dummy_batch(batch_size: int = 2, img_hw: Tuple[int, int] = (32, 64),
                map_size: Tuple[int, int] = (40, 24), boxes_per_sample: Sequence[int] = (3, 2),
                fut_steps: int = 12, box_range: float = 30.0, seed: int = 0) -> dict:
    """A random collated batch with every key of the contract (targets as per-sample lists)."""
    g = torch.Generator().manual_seed(seed)
    counts = list(boxes_per_sample)[:batch_size] + [0] * max(0, batch_size - len(boxes_per_sample))
    batch = dict(
        img=torch.randn(batch_size, len(CAMERAS), 3, *img_hw, generator=g),
        ego2img=ring_ego2img(img_hw).expand(batch_size, -1, -1, -1).clone(),
        gt_map=(torch.rand(batch_size, len(MAP_CLASSES), *map_size, generator=g) > 0.8).to(torch.uint8),
        metas=[dict(sample_token=f'dummy{i}', img_shape=tuple(img_hw), cams=list(CAMERAS))
               for i in range(batch_size)])
    keys = ('gt_boxes', 'gt_labels', 'gt_attrs', 'gt_traj', 'gt_traj_mask')
    for key in keys:
        batch[key] = []
    for num in counts:
        xy = (torch.rand(num, 2, generator=g) * 2 - 1) * box_range
        z = torch.rand(num, 1, generator=g)
        wlh = torch.rand(num, 3, generator=g) * 3 + 0.5
        yaw = (torch.rand(num, 1, generator=g) * 2 - 1) * torch.pi
        vel = torch.randn(num, 2, generator=g)
        batch['gt_boxes'].append(torch.cat([xy, z, wlh, yaw, vel], 1))
        batch['gt_labels'].append(torch.randint(0, len(DETECTION_CLASSES), (num,), generator=g))
        batch['gt_attrs'].append(torch.full((num,), -1, dtype=torch.long))
        batch['gt_traj'].append(torch.cumsum(torch.randn(num, fut_steps, 2, generator=g), 1))
        batch['gt_traj_mask'].append(torch.ones(num, fut_steps, dtype=torch.bool))
    return batch
