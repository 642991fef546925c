"""BEVMapSegHead: per-class BEV map segmentation (divider, ped_crossing, boundary).

The map raster covers its own range (default x +-30 m, y +-15 m at 0.15 m -> 400 x 200,
HDMapNet/BEVerse) which differs from the model's BEV range, so the head first resamples the
BEV features over the map range at 1/2**num_upsample of the raster size (``F.grid_sample``),
then refines with convs and upsamples x2 per stage to the raster size.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...constants import MAP_CLASSES
from ...geometry import bev_grid_to_ego
from ...registry import HEADS, LOSSES
from .bev_sampling import ego_xy_to_grid

__all__ = ['BEVMapSegHead']


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


@HEADS.register_module()
class BEVMapSegHead(nn.Module):
    """BEV features (B, C, H, W) over ``pc_range`` -> map logits (B, N_map, Hm, Wm) over ``map_range``."""

    def __init__(self, pc_range: Sequence[float], in_channels: int = 256, mid_channels: int = 128,
                 map_range: Sequence[float] = (-30.0, -15.0, 30.0, 15.0),
                 map_size: Sequence[int] = (400, 200), num_upsample: int = 2,
                 class_names: Sequence[str] = MAP_CLASSES, loss_bce: Optional[dict] = None,
                 loss_dice: Optional[dict] = None):
        super().__init__()
        scale = 2 ** num_upsample
        if map_size[0] % scale or map_size[1] % scale:
            raise ValueError(f'BEVMapSegHead: map_size {tuple(map_size)} must be divisible by '
                             f'2**num_upsample = {scale}; change num_upsample or map_size')
        self.pc_range = tuple(float(v) for v in pc_range)
        self.map_range, self.map_size = tuple(map_range), tuple(int(s) for s in map_size)
        self.class_names = tuple(class_names)
        coarse = (self.map_size[0] // scale, self.map_size[1] // scale)
        xy = torch.from_numpy(bev_grid_to_ego(self.map_range, coarse)).float()  # (h, w, 2) ego metres
        bev_range = (self.pc_range[0], self.pc_range[1], self.pc_range[3], self.pc_range[4])
        self.register_buffer('grid', ego_xy_to_grid(xy, bev_range)[None], persistent=False)  # (1, h, w, 2)
        self.stem = nn.Sequential(_conv_bn_relu(in_channels, mid_channels), _conv_bn_relu(mid_channels, mid_channels))
        chans = [mid_channels // 2 ** i for i in range(num_upsample + 1)]
        self.ups = nn.ModuleList(_conv_bn_relu(chans[i], chans[i + 1]) for i in range(num_upsample))
        self.classifier = nn.Conv2d(chans[-1], len(self.class_names), 1)
        nn.init.constant_(self.classifier.bias, -2.0)  # thin layers: start near p = 0.12
        self.loss_bce = LOSSES.build(loss_bce or dict(type='BinaryCrossEntropyLoss', pos_weight=[2.0] * len(self.class_names)))
        self.loss_dice = LOSSES.build(loss_dice or dict(type='DiceLoss', loss_weight=1.0))

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """bev (B, C, H, W) -> logits (B, N_map, Hm, Wm)."""
        grid = self.grid.expand(bev.shape[0], -1, -1, -1)
        x = F.grid_sample(bev, grid, mode='bilinear', padding_mode='zeros', align_corners=False)
        x = self.stem(x)  # (B, mid, Hm/s, Wm/s)
        for up in self.ups:
            x = up(F.interpolate(x, scale_factor=2.0, mode='bilinear', align_corners=False))
        return self.classifier(x)

    def _target(self, batch: dict, logits: torch.Tensor) -> torch.Tensor:
        if 'gt_map' not in batch:
            raise KeyError(f"BEVMapSegHead.loss: batch has no 'gt_map' (keys: {sorted(batch)}); "
                           f"drop heads.map from the config or add the map target to the pipeline")
        gt = batch['gt_map']
        if isinstance(gt, (list, tuple)):
            gt = torch.stack(list(gt))
        if tuple(gt.shape[1:]) != tuple(logits.shape[1:]):
            raise ValueError(f'BEVMapSegHead.loss: gt_map has shape {tuple(gt.shape)} but the head '
                             f'predicts {tuple(logits.shape)}; set map_size/class_names to match the '
                             f'dataset (map_size={self.map_size})')
        return gt.to(logits.device)

    def loss(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """BCE + dice between the logits and ``batch['gt_map']`` (B, N_map, Hm, Wm) in {0, 1}."""
        logits = self(bev)
        target = self._target(batch, logits).float()
        return dict(loss_bce=self.loss_bce(logits, target), loss_dice=self.loss_dice(logits, target))

    def decode(self, bev: torch.Tensor, batch: Optional[dict] = None,
               context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """``map_probs`` (B, N_map, Hm, Wm) float32 in [0, 1] (tensors only: the exported graph's output)."""
        return dict(map_probs=self(bev).sigmoid().float())

    @torch.no_grad()
    def predict(self, bev: torch.Tensor, batch: Optional[dict] = None,
                context: Optional[dict] = None) -> List[Dict[str, torch.Tensor]]:
        """Per sample ``map_probs`` (N_map, Hm, Wm) float32 in [0, 1]."""
        return [dict(map_probs=p) for p in self.decode(bev, batch, context)['map_probs']]
