"""BEVUNet: a 3-level U-Net over BEV features (seed 000 Fig. 1: the unified BEV features before
the task heads).  Any H, W: the decoder resizes to each skip's size."""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import BACKBONES


def _block(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


@BACKBONES.register_module()
class BEVUNet(nn.Module):
    """(B, in_channels, H, W) -> (B, out_channels, H, W); `channels` per level (3 levels)."""

    def __init__(self, in_channels: int, channels: Sequence[int] = (64, 128, 256), out_channels: int = 64):
        super().__init__()
        if len(channels) != 3:
            raise ValueError(f'BEVUNet: channels={tuple(channels)}: expected 3 levels')
        c1, c2, c3 = (int(c) for c in channels)
        self.enc1, self.enc2, self.enc3 = _block(in_channels, c1), _block(c1, c2, 2), _block(c2, c3, 2)
        self.dec2, self.dec1 = _block(c3 + c2, c2), _block(c2 + c1, c1)
        self.out = nn.Conv2d(c1, int(out_channels), 1)
        self.out_channels = int(out_channels)

    @staticmethod
    def _up(x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return torch.cat([F.interpolate(x, size=skip.shape[-2:], mode='bilinear', align_corners=False), skip], 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        return self.out(self.dec1(self._up(self.dec2(self._up(e3, e2)), e1)))
