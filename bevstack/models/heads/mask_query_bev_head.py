"""MaskQueryBEVHead: N learnable queries decode class (K + 1), 3D attributes and a BEV footprint mask
per query (mask logits = <mask embedding_q, F(x, y)>), 4 layers with auxiliary losses; Hungarian
matching (MaskHungarianMatcher), CE (no-object weight 0.1), BCE + dice, L1 (the mean over the 8 attributes,
centres normalised to the BEV range); inference without NMS
(foreground probability > 0.5, per-cell argmax of score x mask probability, Mask2Former's 0.8 rule, in rounds;
``min_piece_area``: each segment then split into its connected pieces, specks dropped, `mask_pieces`)."""
from __future__ import annotations

from typing import Dict, List, Optional

import torch
import torch.nn.functional as F
from torch import nn

from bevstack.errors import ConfigValueError
from bevstack.models.utils import MaskHungarianMatcher, SinePositionalEncoding2D
from bevstack.registry import HEADS

from .mask_pieces import min_piece_cells
from .mask_query_decoder import (N_ATTRS, MaskDecoderLayer, centre_on_footprint, decode_attrs, encode_attrs,
                                 merge_segments, split_decoded)


def _mlp(dim: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim), nn.ReLU(inplace=True),
                         nn.Linear(dim, out))


@HEADS.register_module()
class MaskQueryBEVHead(nn.Module):
    """bev (B, D, H, W) -> per layer class logits (B, N, K + 1), attributes (B, N, 8), mask logits (B, N, H, W).

    ``point_cloud_range`` (the model's BEV range) normalises the box centres of the attribute code.
    ``instance_set``: ``predict`` also returns mask AP's ranked instances (every query's mask or pieces), what
    tools/test.py scores; a deployed model sets it False (0.15-0.6 s of CPU per 100 x 512^2 scan, and the Q
    masks' copy off the GPU, docs/benchmarks_indoorbev.md)."""

    def __init__(self, num_classes: int = 9, in_channels: int = 256, num_queries: int = 100, num_layers: int = 4,
                 heads: int = 8, self_attn: str = 'standard', cls_weight: float = 2.0, mask_weight: float = 5.0,
                 dice_weight: float = 5.0, reg_weight: float = 5.0, no_object_weight: float = 0.1,
                 score_threshold: float = 0.5, overlap_threshold: float = 0.8, merge_rounds: int = 3,
                 min_piece_area: Optional[float] = None, instance_set: bool = True, point_cloud_range=None):
        super().__init__()
        if point_cloud_range is None or len(point_cloud_range) != 6:
            raise ConfigValueError(f'MaskQueryBEVHead: point_cloud_range must be the model\'s (x_min, y_min, z_min, '
                                   f'x_max, y_max, z_max), got {point_cloud_range!r}; set model.head.point_cloud_range '
                                   "(the configs pass ref('pc_range'))")
        self.point_cloud_range = tuple(float(v) for v in point_cloud_range)
        self.num_classes, self.score_threshold, self.overlap_threshold = num_classes, score_threshold, overlap_threshold
        self.heads, self.merge_rounds = heads, merge_rounds
        if min_piece_area is not None and not min_piece_area > 0:
            raise ConfigValueError(f'MaskQueryBEVHead: min_piece_area must be an area in m^2 > 0 or None (no pieces), '
                                   f'got {min_piece_area!r} (model.head.min_piece_area)')
        self.min_piece_area = min_piece_area
        self.instance_set = instance_set
        self.query = nn.Embedding(num_queries, in_channels)
        self.query_pos = nn.Embedding(num_queries, in_channels)
        self.pos = SinePositionalEncoding2D(in_channels // 2)
        self.layers = nn.ModuleList(MaskDecoderLayer(in_channels, heads, self_attn=self_attn) for _ in range(num_layers))
        self.cls_branch = nn.Linear(in_channels, num_classes + 1)
        self.attr_branch = _mlp(in_channels, N_ATTRS)
        self.mask_embed = _mlp(in_channels, in_channels)
        self.matcher = MaskHungarianMatcher(cls_weight, mask_weight, dice_weight, reg_weight)
        self.weights = dict(cls=cls_weight, mask=mask_weight, dice=dice_weight, reg=reg_weight)
        class_weight = torch.ones(num_classes + 1)
        class_weight[-1] = no_object_weight
        self.register_buffer('class_weight', class_weight, persistent=False)

    def _outputs(self, q: torch.Tensor, bev: torch.Tensor) -> Dict[str, torch.Tensor]:
        attrs = self.attr_branch(q)
        # the normalised centre through a sigmoid, as DETR's boxes
        attrs = torch.cat([attrs[..., :3], attrs[..., 3:6].sigmoid(), attrs[..., 6:]], -1)
        return dict(cls=self.cls_branch(q), attrs=attrs, masks=torch.einsum('bqd,bdhw->bqhw', self.mask_embed(q), bev))

    def forward(self, bev: torch.Tensor) -> List[Dict[str, torch.Tensor]]:
        b, _, h, w = bev.shape
        value = bev.flatten(2)  # (B, C, H x W): the cross-attention reads the BEV as it lies
        key = value + self.pos(h, w, bev.device).flatten(2).to(bev.dtype)
        q = self.query.weight[None].expand(b, -1, -1)
        qpos = self.query_pos.weight[None].expand(b, -1, -1)
        outs = []
        for layer in self.layers:
            q = layer(q, qpos, key, value)
            outs.append(self._outputs(q, bev))
        return outs

    def _layer_loss(self, out, gt_labels, gt_masks, gt_attrs):
        b = out['cls'].shape[0]
        target = torch.full(out['cls'].shape[:2], self.num_classes, dtype=torch.long, device=out['cls'].device)
        logits, masks, attrs, pred_attrs = [], [], [], []
        for i in range(b):
            qi, gi = self.matcher.assign(out['cls'][i], out['masks'][i], out['attrs'][i], gt_labels[i], gt_masks[i],
                                         gt_attrs[i])
            target[i, qi] = gt_labels[i][gi]
            logits.append(out['masks'][i][qi])
            masks.append(gt_masks[i][gi].float())
            pred_attrs.append(out['attrs'][i][qi])
            attrs.append(gt_attrs[i][gi])
        loss_cls = F.cross_entropy(out['cls'].flatten(0, 1), target.flatten(), weight=self.class_weight)
        logits, masks = torch.cat(logits).flatten(1), torch.cat(masks).flatten(1)
        n = max(len(logits), 1)
        if len(logits):
            bce = F.binary_cross_entropy_with_logits(logits, masks, reduction='none').mean(1).sum() / n
            p = logits.sigmoid()
            dice = (1 - (2 * (p * masks).sum(1) + 1) / (p.sum(1) + masks.sum(1) + 1)).sum() / n
            reg = F.l1_loss(torch.cat(pred_attrs), torch.cat(attrs))  # mean over instances and the 8 attributes
        else:
            bce = dice = reg = out['masks'].sum() * 0
        return {'loss_cls': self.weights['cls'] * loss_cls, 'loss_mask': self.weights['mask'] * bce,
                'loss_dice': self.weights['dice'] * dice, 'loss_reg': self.weights['reg'] * reg}

    def loss(self, bev: torch.Tensor, batch: dict, context: dict) -> Dict[str, torch.Tensor]:
        """batch: gt_labels, gt_masks (G, H, W) and gt_boxes (G, >= 7) lists; every layer adds its losses."""
        outs = self.forward(bev)
        labels = [t.to(bev.device).long() for t in batch['gt_labels']]
        masks = [t.to(bev.device) for t in batch['gt_masks']]
        attrs = [encode_attrs(t.to(bev.device).float(), self.point_cloud_range) for t in batch['gt_boxes']]
        losses = {}
        for k, out in enumerate(outs):
            suffix = '' if k == len(outs) - 1 else f'_d{k}'
            losses.update({f'{name}{suffix}': v for name, v in self._layer_loss(out, labels, masks, attrs).items()})
        return losses

    @torch.no_grad()
    def predict(self, bev: torch.Tensor, batch: dict, context: dict) -> List[dict]:
        """Per sample: masks (K, H, W) bool, labels, scores, boxes (K, 7), panoptic (H, W) indices (-1 none): the
        kept, merged segments (PQ, mIoU); and ``inst_masks`` / ``inst_labels`` / ``inst_scores``, every query's
        mask for mask AP (`instance_set`; only with ``self.instance_set``, an evaluation output: off, only the kept
        rows and the panoptic map leave the device). The split of `decode`: eager and the ONNX export share one
        merge."""
        return split_decoded(self.decode(bev, batch, context), self.piece_cells(bev.shape[-2:]),
                             self.point_cloud_range, self.instance_set)

    def piece_cells(self, grid) -> int:
        """``min_piece_area`` in cells of the (H, W) BEV (0: segments stay whole, Mask2Former's output)."""
        return min_piece_cells(self.min_piece_area, self.point_cloud_range, tuple(grid))

    @torch.no_grad()
    def decode(self, bev: torch.Tensor, batch: dict, context: dict) -> Dict[str, torch.Tensor]:
        """Tensor-only ``predict`` in fixed shapes (the ONNX export's outputs): per query ``scores``,
        ``labels`` (B, Q), ``keep`` (B, Q) bool (score > threshold and survives the merge), ``boxes``
        (B, Q, 7; x, y at the centroid of the query's mask, `centre_on_footprint`), ``mask_probs`` (B, Q, H, W)
        and ``panoptic`` (B, H, W), indices into the kept queries in query order (-1 none). ``predict`` per
        sample = the ``keep`` rows, masks ``mask_probs > 0.5``."""
        out = self.forward(bev)[-1]
        score, label = out['cls'].softmax(-1)[..., :-1].max(-1)
        probs = out['masks'].sigmoid()
        pan, alive = merge_segments(score, score > self.score_threshold, probs, self.overlap_threshold,
                                    self.merge_rounds)
        b, q = score.shape
        boxes = decode_attrs(out['attrs'].reshape(b * q, -1), self.point_cloud_range).view(b, q, -1)
        boxes = centre_on_footprint(boxes, probs, self.point_cloud_range)
        return dict(scores=score, labels=label, keep=alive, boxes=boxes, mask_probs=probs, panoptic=pan)
