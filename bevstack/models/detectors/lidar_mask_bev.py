"""LidarMaskBEVDetector: one LiDAR scan -> point encoder (AxisFusionPCCN) -> BEV backbone (SwinBEVBackbone)
-> neck (BEVUpsampleNeck) -> mask-query head, on the project's head protocol (loss / predict)."""
from __future__ import annotations

from typing import Dict, List

import torch
from torch import nn

from ...registry import BACKBONES, DETECTORS, ENCODERS, HEADS, NECKS
from .modes import run_mode


@DETECTORS.register_module()
class LidarMaskBEVDetector(nn.Module):
    """batch['points']: B tensors (N_b, >= 4) in the LiDAR frame; GT as MaskQueryBEVHead.loss reads it."""

    def __init__(self, point_encoder: dict, backbone: dict, neck: dict, head: dict):
        super().__init__()
        self.point_encoder = ENCODERS.build(point_encoder)
        self.backbone = BACKBONES.build(backbone)
        self.neck = NECKS.build(neck)
        self.head = HEADS.build(head)

    def extract_bev(self, batch: dict) -> torch.Tensor:
        return self.neck(self.backbone(self.point_encoder(batch['points'])))

    def forward(self, batch: dict, mode: str = 'loss'):
        return run_mode(self, batch, mode)

    def loss(self, batch: dict) -> Dict[str, torch.Tensor]:
        return {f'mask.{k}': v for k, v in self.head.loss(self.extract_bev(batch), batch, {}).items()}

    @torch.no_grad()
    def predict(self, batch: dict) -> List[dict]:
        """Per sample the head's prediction; a scan with no point in range predicts nothing."""
        parts = self.head.predict(self.extract_bev(batch), batch, {})
        metas = batch.get('metas') or [{} for _ in parts]
        for i, pts in enumerate(batch['points']):
            if not self.point_encoder.cell_index(pts[:, :3].float())[3].any():
                parts[i] = {k: v[:0] if k != 'panoptic' else torch.full_like(v, -1) for k, v in parts[i].items()}
        return [dict(sample_token=m.get('sample_token'), **p) for m, p in zip(metas, parts)]

    @torch.no_grad()
    def decode_tensors(self, batch: dict) -> Dict[str, torch.Tensor]:
        """Tensor-only ``predict`` (what the ONNX export traces): batch['points'] (B, N_max, >= 4) padded
        scans, batch['num_points'] (B,) their point counts -> the head's ``decode`` outputs, a scan with no
        point in range keeping nothing (``keep`` False, ``scores`` 0, ``panoptic`` -1) as ``predict``."""
        bev, in_range = self.point_encoder.forward_padded(batch['points'], batch['num_points'])
        out = self.head.decode(self.neck(self.backbone(bev)), batch, {})
        out['keep'] = out['keep'] & in_range[:, None]
        out['scores'] = out['scores'] * in_range[:, None].to(out['scores'])  # score 0: no instance for mask AP
        out['panoptic'] = torch.where(in_range[:, None, None], out['panoptic'], torch.full_like(out['panoptic'], -1))
        return out
