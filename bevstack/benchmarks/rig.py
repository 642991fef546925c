"""The synthetic 6-camera ring rig that the benchmarks feed when a config has no usable dataset."""
from __future__ import annotations

import math

import torch

from bevstack.constants import CAMERAS

__all__ = ['ring_rig']


def ring_rig(h: int, w: int) -> torch.Tensor:
    """(6, 4, 4) ego2img of six pinhole cameras 1.5 m up, nuScenes-like yaws and ~70 deg field of view."""
    yaws = torch.tensor([0.0, -55.0, 55.0, 180.0, 110.0, -110.0]) * math.pi / 180  # CAMERAS order
    focal = w / (2 * math.tan(math.radians(35)))
    k = torch.tensor([[focal, 0, w / 2], [0, focal, h / 2], [0, 0, 1.0]])
    mats = torch.zeros(len(CAMERAS), 4, 4)
    for i, yaw in enumerate(yaws):
        c, s = math.cos(yaw), math.sin(yaw)
        rot = torch.tensor([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])  # ego -> camera axes
        mats[i, :3, :3] = k @ rot
        mats[i, :3, 3] = k @ (rot @ torch.tensor([0.0, 0.0, -1.5]))
        mats[i, 3, 3] = 1
    return mats
