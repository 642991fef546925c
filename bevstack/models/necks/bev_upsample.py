"""BEVUpsampleNeck: every backbone stage through a 1x1 conv + GroupNorm, upsampled (bilinear) to the
full BEV size and summed into one (B, D, H, W) map (D = 256 by default). ``output_conv``: a 3 x 3 conv + GroupNorm
+ ReLU on the sum, FPN's output convolution (Lin et al. 2017; Mask2Former's pixel decoder ends its finest level so)."""
from __future__ import annotations

from typing import List, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from bevstack.registry import NECKS


@NECKS.register_module()
class BEVUpsampleNeck(nn.Module):
    def __init__(self, in_channels: Sequence[int], out_channels: int = 256, groups: int = 32,
                 output_conv: bool = False):
        super().__init__()
        g = max(1, min(groups, out_channels))
        while out_channels % g:
            g -= 1
        self.lateral = nn.ModuleList(nn.Sequential(nn.Conv2d(c, out_channels, 1, bias=False),
                                                   nn.GroupNorm(g, out_channels)) for c in in_channels)
        self.out_channels = out_channels
        self.output = nn.Sequential(nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False),
                                    nn.GroupNorm(g, out_channels), nn.ReLU(inplace=True)) if output_conv else None

    def forward(self, feats: List[torch.Tensor]) -> torch.Tensor:
        if len(feats) != len(self.lateral):
            raise ValueError(f'BEVUpsampleNeck: {len(feats)} feature maps for {len(self.lateral)} in_channels')
        size = feats[0].shape[-2:]
        out = self.lateral[0](feats[0])
        for lat, f in zip(self.lateral[1:], feats[1:]):
            out = out + F.interpolate(lat(f), size=size, mode='bilinear', align_corners=False)
        return out if self.output is None else self.output(out)
