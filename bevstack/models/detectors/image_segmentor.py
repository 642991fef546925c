"""ImageSegmentor: one image -> backbone -> segmentation head -> logits at input size.

The head follows the detectors' protocol (docs/adding_a_head.md): ``loss(feats, batch, context)``
-> named losses, ``predict(feats, batch, context)`` -> one dict per sample. With ``rejection=``
(a POSTPROCESSORS config, e.g. ``DepthPlaneRejection``) ``predict`` also returns
``seg_labels_rejected`` from the batch's ``depth (B, H, W)`` and ``intrinsic (B, 3, 3)``.
"""
from __future__ import annotations

from typing import Dict, List, Optional

import numpy as np
import torch
import torch.nn as nn

from ...registry import BACKBONES, DETECTORS, HEADS, POSTPROCESSORS
from .modes import run_mode

__all__ = ['ImageSegmentor', 'reject']


@DETECTORS.register_module()
class ImageSegmentor(nn.Module):
    """``forward(batch, mode='loss'|'predict'|'tensor')`` over ``batch['img'] (B, 3, H, W)``."""

    def __init__(self, backbone: dict, decode_head: dict, rejection: Optional[dict] = None):
        super().__init__()
        self.backbone = BACKBONES.build(backbone)
        self.decode_head = HEADS.build(decode_head)
        if rejection is not None:
            import bevstack.postprocess  # noqa: F401  (registers the post-processors)
        self.rejection = POSTPROCESSORS.build(rejection) if rejection is not None else None

    def _feats(self, batch: dict):
        img = batch['img']
        if img.ndim != 4:
            raise ValueError(f"ImageSegmentor: batch['img'] must be (B, 3, H, W), got {tuple(img.shape)}")
        return self.backbone(img)

    def forward(self, batch: dict, mode: str = 'loss'):
        return run_mode(self, batch, mode)

    def forward_tensor(self, batch: dict) -> torch.Tensor:
        """(B, num_classes, H, W) logits at the input size."""
        return self.decode_head.logits(self._feats(batch), batch['img'].shape[-2:])

    def loss(self, batch: dict) -> Dict[str, torch.Tensor]:
        return self.decode_head.loss(self._feats(batch), batch, {})

    @torch.no_grad()
    def predict(self, batch: dict) -> List[dict]:
        parts = self.decode_head.predict(self._feats(batch), batch, {})
        metas = batch.get('metas') or [{} for _ in parts]
        results = []
        for i, (meta, part) in enumerate(zip(metas, parts)):
            res = dict(sample_token=meta.get('sample_token'), seg_labels=part['seg_labels'].cpu())
            if self.rejection is not None and 'depth' in batch:
                res.update(reject(self.rejection, res['seg_labels'], batch, i))
            results.append(res)
        return results


def reject(rejection, seg_labels: torch.Tensor, batch: dict, i: int) -> dict:
    """``seg_labels_rejected`` and ``plane_found`` of sample ``i``: ``rejection`` (DepthPlaneRejection) on its
    labels with the batch's ``depth`` and ``intrinsic`` (also the ONNX predictor's Python step)."""
    out = rejection(seg_labels.cpu().numpy(), batch['depth'][i].cpu().numpy(), batch['intrinsic'][i].cpu().numpy())
    return dict(seg_labels_rejected=torch.from_numpy(out['labels'].astype(np.int64)), plane_found=out['plane_found'])
