"""CoarseFineBEVDetector: images -> backbone -> neck -> CoarseFineSampler -> SparseFeaturePulling
-> BEV backbone (BEVUNet) -> task heads (PointBeV's sparse view transform with the seed-000 heads).

Training runs two passes: a coarse pass without gradients whose anchor scores pick the fine cells,
then the pass over coarse + fine cells whose heads' losses count only the sampled cells
(``context['loss_mask']``).  Anchor score (PointBeV is binary; this is our multi-class choice): the
largest probability among the classes other than `flat_class` (navigable_flat), so the fine pass
densifies around obstacles, vegetation and rough ground.  Inference samples with the sampler's
`val_mode` (dense by default: every cell, one pass).  Heads follow MultiTaskBEVDetector's protocol.

``sparse_bev=True`` (PointBeV's sparse UNet and heads): whenever the sampled cells are not every
cell, the BEV backbone and the heads run on the sampled cells only (a SparseBEV: submanifold convs
by index gathers, bevstack/models/utils/sparse_conv.py) and the losses are taken there; the coarse
pass's anchor scores too.  With every cell sampled (the dense twin, `val_mode='dense'` inference)
the dense modules run: the same weights, the same map.  ``predict`` always returns dense maps: with a
non-dense `val_mode` it runs the dense modules on the scattered sampled cells (unsampled = zero).
``sparse_fill`` (SparseBEV.fill): what the sparse convs read at an unsampled neighbour, 'mean' (the
window's sampled mean, so the sparse-trained convs see the dense inference's input scale; the default)
or 'zero' (PointBeV's submanifold rule: its dense inference did not learn here,
docs/experiments/semelev_sparse_fill.md)."""
from __future__ import annotations

from typing import Dict, List, Optional

import torch
import torch.nn as nn

from ...registry import BACKBONES, DETECTORS, ENCODERS, HEADS, NECKS
from ..utils.sparse_bev import SparseBEV, cell_mask
from .modes import run_mode
from .multitask_bev import order_heads


@DETECTORS.register_module()
class CoarseFineBEVDetector(nn.Module):
    """``forward(batch, mode='loss'|'predict')``; the batch holds img (B, N_cam, 3, H, W), ego2img,
    metas (img_shape) and, for the losses, the heads' GT (gt_sem, gt_elev)."""

    def __init__(self, img_backbone: dict, sampler: dict, pulling: dict, bev_backbone: dict, heads: dict,
                 img_neck: Optional[dict] = None, feat_level: int = 0, anchor_head: str = 'sem', flat_class: int = 0,
                 task_weights: Optional[Dict[str, float]] = None, sparse_bev: bool = False, sparse_fill: str = 'mean'):
        super().__init__()
        self.img_backbone = BACKBONES.build(img_backbone)
        self.img_neck = NECKS.build(img_neck) if img_neck is not None else None
        self.sampler, self.pulling = ENCODERS.build(sampler), ENCODERS.build(pulling)
        self.bev_backbone = BACKBONES.build(bev_backbone)
        built = {name: HEADS.build(cfg) for name, cfg in heads.items() if cfg is not None}
        if anchor_head not in built:
            raise ValueError(f'CoarseFineBEVDetector: anchor_head={anchor_head!r} is not in heads {sorted(built)}')
        self.heads, self.head_order = nn.ModuleDict(built), order_heads(built)
        self.feat_level, self.anchor_head, self.flat_class = int(feat_level), anchor_head, int(flat_class)
        self.task_weights = {name: float((task_weights or {}).get(name, 1.0)) for name in built}
        self.sparse_bev = bool(sparse_bev)
        if sparse_fill not in SparseBEV.FILLS:
            raise ValueError(f'CoarseFineBEVDetector: sparse_fill={sparse_fill!r}; choose one of {SparseBEV.FILLS}')
        self.sparse_fill = sparse_fill

    def image_features(self, batch: dict) -> torch.Tensor:
        img = batch['img']
        b, n = img.shape[:2]
        feats = self.img_backbone(img.flatten(0, 1))
        if self.img_neck is not None:
            feats = self.img_neck(feats)
        f = feats[self.feat_level]
        return f.view(b, n, *f.shape[1:])

    @staticmethod
    def _img_hw(batch: dict):
        metas = batch.get('metas')
        return tuple(int(v) for v in metas[0]['img_shape'][:2]) if metas else tuple(batch['img'].shape[-2:])

    def bev_at(self, feats: torch.Tensor, batch: dict, cells: torch.Tensor, sparse: Optional[bool] = None):
        """BEV features after the BEV backbone from the sampled `cells` (B, N), and the (B, H, W) mask
        of the sampled cells a camera sees.  Dense: a (B, C, H, W) tensor; sparse (``sparse_bev`` and
        not every cell sampled, or `sparse` given): a SparseBEV over the sampled cells."""
        hw = self.sampler.bev_size
        sampled = cell_mask(cells, hw)
        if sparse is None:
            sparse = self.sparse_bev and not bool(sampled.all())
        if not sparse:
            bev, mask = self.pulling(feats, batch['ego2img'].to(feats), self._img_hw(batch), cells)
            return self.bev_backbone(bev), mask
        cell_feats, seen = self.pulling.cell_features(feats, batch['ego2img'].to(feats), self._img_hw(batch), cells)
        mask = torch.zeros_like(sampled).flatten(1).scatter_(1, cells, seen).view_as(sampled)
        return self.bev_backbone(SparseBEV.from_cells(cells, cell_feats, hw, self.sparse_fill)), mask

    def anchor_scores(self, bev, cells: torch.Tensor) -> torch.Tensor:
        """(B, N) the largest non-flat class probability of the anchor head at `cells`."""
        logits = self.heads[self.anchor_head](bev)
        if isinstance(logits, SparseBEV):
            probs = logits.feats.softmax(1)  # (M, K)
            probs[:, self.flat_class] = 0
            return probs.amax(1)[logits.rows_of(cells)]  # every coarse cell is active
        probs = logits.softmax(1).flatten(2)  # (B, K, HW)
        probs[:, self.flat_class] = 0
        return torch.gather(probs.amax(1), 1, cells)

    def sample_cells(self, feats: torch.Tensor, batch: dict) -> torch.Tensor:
        b = feats.shape[0]
        coarse = self.sampler.coarse(b, feats.device, training=self.training, lidar_mask=batch.get('lidar_bev'))
        mode = self.sampler.coarse_mode if self.training else self.sampler.val_mode
        if mode == 'dense':
            return coarse
        with torch.no_grad():
            bev, _ = self.bev_at(feats, batch, coarse)
            fine = self.sampler.fine(self.anchor_scores(bev, coarse), coarse)
        return torch.cat([coarse, fine], 1)  # repeated cells are scattered twice with equal values

    def forward(self, batch: dict, mode: str = 'loss'):
        return run_mode(self, batch, mode)

    def loss(self, batch: dict) -> Dict[str, torch.Tensor]:
        feats = self.image_features(batch)
        bev, mask = self.bev_at(feats, batch, self.sample_cells(feats, batch))
        context, losses = {'loss_mask': mask}, {}
        for name in self.head_order:
            for key, value in self.heads[name].loss(bev, batch, context).items():
                losses[f'{name}.{key}'] = value * self.task_weights[name] if 'loss' in key else value
        losses['sampled_fraction'] = mask.float().mean().detach()
        return losses

    @torch.no_grad()
    def predict(self, batch: dict) -> List[dict]:
        feats = self.image_features(batch)
        bev, _ = self.bev_at(feats, batch, self.sample_cells(feats, batch), sparse=False)
        metas = batch.get('metas') or [{} for _ in range(bev.shape[0])]
        results = [dict(sample_token=m.get('sample_token')) for m in metas]
        context: dict = {}
        for name in self.head_order:
            for res, part in zip(results, self.heads[name].predict(bev, batch, context)):
                res.update({k: v.detach().cpu() if torch.is_tensor(v) else v for k, v in part.items()})
        return results
