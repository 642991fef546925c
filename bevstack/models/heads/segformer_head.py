"""SegFormerHead: the all-MLP decoder of SegFormer over the 4 MiT stages (image segmentation).

As NVlabs/SegFormer ``mmseg/models/decode_heads/segformer_head.py``: per stage a Linear C_i -> E
(``linear_c{i}.proj``), upsample to 1/4, concat (stage 4 first), 1x1 conv + BN + ReLU -> E
(``linear_fuse.conv/bn``), dropout 0.1, 1x1 classifier (``linear_pred``).
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ...registry import HEADS, LOSSES


class MLP(nn.Module):
    """Linear over the channels of a (B, C, H, W) map."""

    def __init__(self, c_in: int, dim: int):
        super().__init__()
        self.proj = nn.Linear(c_in, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        return self.proj(x.flatten(2).transpose(1, 2)).transpose(1, 2).reshape(b, -1, h, w)


class ConvBNReLU(nn.Module):
    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 1, bias=False)
        self.bn = nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)), inplace=True)


@HEADS.register_module()
class SegFormerHead(nn.Module):
    """Multi-level features -> (B, num_classes, H/4, W/4) logits; ``loss`` / ``predict`` take the
    features and the batch (``gt_seg (B, H, W)`` labels at input size, 255 ignored)."""

    requires = ()

    def __init__(self, in_channels: Sequence[int], num_classes: int = 3, embed_dim: int = 256,
                 dropout: float = 0.1, ignore_index: int = 255,
                 loss: Optional[dict] = None):
        super().__init__()
        if len(in_channels) != 4:
            raise ValueError(f'SegFormerHead: in_channels must list the 4 MiT stage dims, got {in_channels}')
        self.num_classes, self.ignore_index = num_classes, ignore_index
        for i, c in enumerate(in_channels):
            self.add_module(f'linear_c{i + 1}', MLP(c, embed_dim))
        self.linear_fuse = ConvBNReLU(4 * embed_dim, embed_dim)
        self.dropout = nn.Dropout2d(dropout)
        self.linear_pred = nn.Conv2d(embed_dim, num_classes, 1)
        self.loss_fn = LOSSES.build(loss or dict(type='WeightedCrossEntropyLoss', class_weight=None,
                                                 ignore_index=ignore_index), num_classes=num_classes)

    def forward(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        size = feats[0].shape[-2:]
        outs: List[torch.Tensor] = []
        for i in (3, 2, 1, 0):  # NVlabs concatenates c4, c3, c2, c1
            x = getattr(self, f'linear_c{i + 1}')(feats[i])
            outs.append(x if i == 0 else F.interpolate(x, size=size, mode='bilinear', align_corners=False))
        return self.linear_pred(self.dropout(self.linear_fuse(torch.cat(outs, 1))))

    def logits(self, feats: Sequence[torch.Tensor], size) -> torch.Tensor:
        """Logits upsampled to the input size ``(H, W)``."""
        return F.interpolate(self.forward(feats), size=tuple(size), mode='bilinear', align_corners=False)

    def loss(self, feats, batch: dict, context: dict) -> Dict[str, torch.Tensor]:
        target = batch['gt_seg']
        logits = self.logits(feats, target.shape[-2:])
        context['seg_logits'] = logits
        return {'loss_ce': self.loss_fn(logits, target.long())}

    def predict(self, feats, batch: dict, context: dict) -> List[dict]:
        logits = self.logits(feats, batch['img'].shape[-2:])
        context['seg_logits'] = logits
        labels = logits.argmax(1)
        return [{'seg_labels': lab} for lab in labels]
