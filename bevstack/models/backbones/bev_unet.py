"""BEVUNet: a 3-level U-Net over BEV features (seed 000 Fig. 1: the unified BEV features before
the task heads).  Any H, W: the decoder resizes to each skip's size.

Dense (a (B, C, H, W) tensor) or sparse (a SparseBEV: the same weights evaluated on the active
cells only, PointBeV's sparse UNet in pure torch: submanifold 3x3 convs, strided convs onto the
coarser cells whose window holds an active cell, bilinear up-sampling read at the skip's cells);
with every cell active both give the same map."""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import BACKBONES
from ..utils import sparse_conv as sp
from ..utils.sparse_bev import SparseBEV


def _block(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


@BACKBONES.register_module()
class BEVUNet(nn.Module):
    """(B, in_channels, H, W) -> (B, out_channels, H, W), or SparseBEV -> SparseBEV on the same
    active cells; `channels` per level (3 levels)."""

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

    def forward(self, x):
        if isinstance(x, SparseBEV):
            return self.forward_sparse(x)
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        return self.out(self.dec1(self._up(self.dec2(self._up(e3, e2)), e1)))

    def forward_sparse(self, x: SparseBEV) -> SparseBEV:
        e1 = sp.run(self.enc1, x)
        e2 = sp.run(self.enc2, e1)
        e3 = sp.run(self.enc3, e2)
        d2 = sp.run(self.dec2, sp.cat([sp.upsample_bilinear(e3, e2), e2]))
        return sp.run(self.out, sp.run(self.dec1, sp.cat([sp.upsample_bilinear(d2, e1), e1])))
