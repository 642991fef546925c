"""QuantifyDetHead: query-based 3D detection over BEV features (DETR3D / BEVFormer family).

Object queries with learned reference points are refined by a stack of decoder layers
(decoder.py); every layer predicts classes and a 10-number box code (box_coder.py) and moves
the reference point. Training matches each layer's predictions to GT with the Hungarian
assigner (focal + L1 cost) and sums focal + L1 losses per layer; inference is NMS-free top-k.
"""
from __future__ import annotations

import copy
import math
from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...constants import ATTRIBUTES, DETECTION_CLASSES
from ...registry import HEADS, LOSSES, MODELS
from ..utils.det_common import (attribute_loss, attribute_tables, fixed_detections,
                                gather_rows, predict_kept)
from ..utils.box_coder import CENTER_IDX, CODE_SIZE, decode_boxes, denormalize_centers, encode_boxes
from ..utils.hungarian import HungarianAssigner3D
from .decoder import QueryDecoderLayer
from .heatmap_query_init import HeatmapQueryInit  # noqa: F401  (registers query_init's type)

__all__ = ['QuantifyDetHead', 'attribute_mask']

DEFAULT_CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)  # BEVFormer


def attribute_mask(classes: Sequence[str] = DETECTION_CLASSES) -> torch.Tensor:
    """(n_cls, n_attr) bool: attributes that share the prefix of the class's default attribute."""
    return attribute_tables(classes)[0]


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(eps, 1 - eps)
    return torch.log(x / (1 - x))


def _mlp_branch(embed_dims: int, out_dims: int, num_fcs: int = 2) -> nn.Sequential:
    layers: List[nn.Module] = []
    for _ in range(num_fcs):
        layers += [nn.Linear(embed_dims, embed_dims), nn.LayerNorm(embed_dims), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers, nn.Linear(embed_dims, out_dims))


@HEADS.register_module()
class QuantifyDetHead(nn.Module):
    """Detection head; ``loss``/``predict`` write the last layer's queries and matches to ``context``.

    Context keys it writes (read by the motion head, docs/models.md): ``det.queries`` (B, Nq, C),
    ``det.boxes`` (B, Nq, 9); in loss mode ``det.assign`` (list of (pred_idx, gt_idx)); in predict
    mode ``det.keep`` (list of (K,) query indices of the returned boxes).
    """

    tracker_context = 'det'  # a tracker follows its predicted boxes and writes back under ``det.*``

    def __init__(self, pc_range: Sequence[float], embed_dims: int = 256, num_query: int = 900,
                 num_layers: int = 6, num_heads: int = 8, ffn_dims: int = 512, num_points: int = 4,
                 dropout: float = 0.1, self_attn: Optional[dict] = None,
                 class_names: Sequence[str] = DETECTION_CLASSES, code_weights=DEFAULT_CODE_WEIGHTS,
                 loss_cls: Optional[dict] = None, loss_bbox: Optional[dict] = None,
                 loss_attr_weight: float = 0.2, assigner: Optional[dict] = None,
                 max_num: int = 300, score_threshold: float = 0.0,
                 post_center_range: Optional[Sequence[float]] = None, with_attr: bool = True,
                 query_init: Optional[dict] = None):
        super().__init__()
        if len(pc_range) != 6:
            raise ValueError(f'QuantifyDetHead: pc_range must be (x_min, y_min, z_min, x_max, y_max, '
                             f'z_max), got {pc_range!r}')
        if len(code_weights) != CODE_SIZE:
            raise ValueError(f'QuantifyDetHead: code_weights needs {CODE_SIZE} numbers, got {code_weights!r}')
        self.pc_range = tuple(float(v) for v in pc_range)
        num_classes = len(class_names)
        self.embed_dims, self.num_query, self.num_classes = embed_dims, num_query, num_classes
        self.max_num, self.score_threshold = min(max_num, num_query * num_classes), score_threshold
        self.post_center_range = post_center_range
        # queries: learned (DETR3D) or, with ``query_init=dict(type='HeatmapQueryInit')``, the peaks
        # of a BEV centre heatmap (TransFusion; heatmap_query_init.py)
        self.query_init = None
        if query_init is not None:
            init_cfg = dict(embed_dims=embed_dims, num_classes=num_classes, num_query=num_query,
                            pc_range=self.pc_range)
            init_cfg.update(query_init)
            self.query_init = MODELS.build(init_cfg)
        else:
            self.query_embedding = nn.Embedding(num_query, 2 * embed_dims)  # (query_pos | query)
            self.reference_points = nn.Linear(embed_dims, 3)
        self.layers = nn.ModuleList(
            QueryDecoderLayer(embed_dims, num_heads, ffn_dims, num_points, dropout, copy.deepcopy(self_attn))
            for _ in range(num_layers))
        self.cls_branches = nn.ModuleList(_mlp_branch(embed_dims, num_classes) for _ in range(num_layers))
        self.reg_branches = nn.ModuleList(_mlp_branch(embed_dims, CODE_SIZE) for _ in range(num_layers))
        self.attr_branch = _mlp_branch(embed_dims, len(ATTRIBUTES), num_fcs=1) if with_attr else None
        self.loss_attr_weight = loss_attr_weight
        self.register_buffer('code_weights', torch.tensor(code_weights, dtype=torch.float32),
                             persistent=False)
        attr_mask, default_attr = attribute_tables(class_names)
        self.register_buffer('attr_mask', attr_mask, persistent=False)
        self.register_buffer('default_attr', default_attr, persistent=False)
        self.loss_cls = LOSSES.build(loss_cls or dict(type='FocalLoss', alpha=0.25, gamma=2.0, loss_weight=2.0))
        self.loss_bbox = LOSSES.build(loss_bbox or dict(type='L1Loss', loss_weight=0.25))
        self.assigner = HungarianAssigner3D(**(assigner or {}))
        self._init_weights()

    def _init_weights(self) -> None:
        prior = -math.log((1 - 0.01) / 0.01)  # focal-loss prior p = 0.01
        for branch in self.cls_branches:
            nn.init.constant_(branch[-1].bias, prior)
        if self.query_init is None:
            nn.init.xavier_uniform_(self.reference_points.weight)
            nn.init.zeros_(self.reference_points.bias)

    # ------------------------------------------------------------------ forward
    def forward(self, bev: torch.Tensor) -> Dict[str, object]:
        """bev (B, C, H, W) -> per-layer ``cls_scores`` [(B, Nq, n_cls)], ``bbox_preds`` [(B, Nq, 10)]
        (centre in ego metres), ``queries`` (B, Nq, C) of the last layer and ``attr_logits``; with a
        heatmap query init also its ``init`` outputs (heatmap logits, peak scores)."""
        b = bev.shape[0]
        init = None
        if self.query_init is not None:
            init = self.query_init(bev)
            query, query_pos, ref = init['query'], init['query_pos'], init['ref']  # (B, Nq, C|C|3)
        else:
            query_pos, query = self.query_embedding.weight.split(self.embed_dims, dim=1)
            query_pos = query_pos.unsqueeze(0).expand(b, -1, -1)  # (B, Nq, C)
            query = query.unsqueeze(0).expand(b, -1, -1)
            ref = self.reference_points(query_pos).sigmoid()  # (B, Nq, 3) in [0, 1]
        cls_scores, bbox_preds = [], []
        center_idx = list(CENTER_IDX)
        for layer, cls_branch, reg_branch in zip(self.layers, self.cls_branches, self.reg_branches):
            query = layer(query, query_pos, ref[..., :2], bev)
            delta = reg_branch(query)  # (B, Nq, 10)
            new_ref = (inverse_sigmoid(ref) + delta[..., center_idx]).sigmoid()
            centers = denormalize_centers(new_ref, self.pc_range)
            codes = torch.cat([centers[..., :2], delta[..., 2:4], centers[..., 2:], delta[..., 5:]], -1)
            cls_scores.append(cls_branch(query))
            bbox_preds.append(codes)
            ref = new_ref.detach()  # iterative refinement; gradients stay within a layer
        attr_logits = self.attr_branch(query) if self.attr_branch is not None else None
        return dict(cls_scores=cls_scores, bbox_preds=bbox_preds, queries=query, attr_logits=attr_logits,
                    init=init)

    # --------------------------------------------------------------------- loss
    def _targets(self, batch: dict) -> Tuple[List[torch.Tensor], List[torch.Tensor]]:
        for key in ('gt_boxes', 'gt_labels'):
            if key not in batch:
                raise KeyError(f"QuantifyDetHead.loss: batch has no '{key}' (keys: {sorted(batch)})")
        boxes, labels = list(batch['gt_boxes']), list(batch['gt_labels'])
        for i, (bx, lb) in enumerate(zip(boxes, labels)):
            if bx.ndim != 2 or bx.shape[1] != 9 or lb.shape != bx.shape[:1]:
                raise ValueError(f'QuantifyDetHead.loss: sample {i}: gt_boxes must be (M, 9) and '
                                 f'gt_labels (M,), got {tuple(bx.shape)} and {tuple(lb.shape)}')
        return boxes, labels

    def _layer_loss(self, cls: torch.Tensor, codes: torch.Tensor, gt_boxes: List[torch.Tensor],
                    gt_labels: List[torch.Tensor]):
        """Match one layer's predictions and return (loss_cls, loss_bbox, assignments)."""
        b, nq = cls.shape[:2]
        assign = [self.assigner.assign(cls[i].detach(), codes[i].detach(), gt_boxes[i], gt_labels[i],
                                       self.code_weights) for i in range(b)]
        labels = cls.new_full((b, nq), self.num_classes, dtype=torch.long)
        batch_idx = torch.cat([torch.full_like(p, i) for i, (p, _) in enumerate(assign)])
        pred_idx = torch.cat([p for p, _ in assign])
        matched_gt = torch.cat([gt_boxes[i][g] for i, (_, g) in enumerate(assign)])
        labels[batch_idx, pred_idx] = torch.cat([gt_labels[i][g] for i, (_, g) in enumerate(assign)])
        num_pos = float(pred_idx.numel())
        loss_cls = self.loss_cls(cls.flatten(0, 1), labels.flatten(), avg_factor=num_pos)
        target = encode_boxes(matched_gt.to(codes.dtype))  # (P, 10)
        target = torch.nan_to_num(target)  # GT without velocity (NaN) is not penalised below
        weight = self.code_weights.expand_as(target) * torch.isfinite(
            encode_boxes(matched_gt)).to(codes.dtype)
        loss_bbox = self.loss_bbox(codes[batch_idx, pred_idx], target, weight, avg_factor=num_pos)
        return loss_cls, loss_bbox, assign

    def loss(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Per-layer focal + L1 losses (``d{i}.`` prefix for auxiliary layers) and the attribute loss."""
        out = self(bev)
        gt_boxes, gt_labels = self._targets(batch)
        n_layers = len(out['cls_scores'])
        losses: Dict[str, torch.Tensor] = {}
        for i, (cls, codes) in enumerate(zip(out['cls_scores'], out['bbox_preds'])):
            loss_cls, loss_bbox, assign = self._layer_loss(cls, codes, gt_boxes, gt_labels)
            prefix = '' if i == n_layers - 1 else f'd{i}.'
            losses[f'{prefix}loss_cls'] = loss_cls
            losses[f'{prefix}loss_bbox'] = loss_bbox
        if out['init'] is not None:
            losses['loss_heatmap'] = self.query_init.loss(out['init']['heat_logits'], gt_boxes, gt_labels)
        if out['attr_logits'] is not None:
            losses['loss_attr'] = self._attr_loss(out['attr_logits'], batch, assign)
        if context is not None:
            context['det.queries'] = out['queries']
            context['det.boxes'] = decode_boxes(out['bbox_preds'][-1])
            context['det.assign'] = assign
        return losses

    def _attr_loss(self, attr_logits: torch.Tensor, batch: dict, assign) -> torch.Tensor:
        """Cross-entropy on the assigned predictions whose GT has an attribute (gt_attrs >= 0)."""
        logits = torch.cat([attr_logits[i, p] for i, (p, _) in enumerate(assign)])
        return attribute_loss(logits, batch, assign, self.loss_attr_weight, attr_logits)

    # ------------------------------------------------------------------ predict
    def decode(self, bev: torch.Tensor, batch: Optional[dict] = None,
               context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Fixed size, tensors only (the exported graph's outputs): the top ``max_num`` (query, class)
        pairs of the last layer, ``boxes`` (B, K, 9), ``scores``, ``labels``, ``attrs`` (B, K) and
        ``valid`` (B, K); writes ``det.index`` (B, K), the pairs' query indices."""
        out = self(bev)
        scores_all = out['cls_scores'][-1].sigmoid()  # (B, Nq, n_cls)
        if out['init'] is not None:  # TransFusion: decoder score x the heatmap peak's score, in the peak's class
            init = out['init']
            scores_all = scores_all * init['peak_scores'][..., None] * F.one_hot(
                init['peak_labels'], self.num_classes).to(scores_all)
        boxes_all = decode_boxes(out['bbox_preds'][-1])  # (B, Nq, 9)
        scores, flat_idx = scores_all.flatten(1).topk(self.max_num, dim=1)
        labels, query_idx = flat_idx % self.num_classes, flat_idx // self.num_classes
        boxes = gather_rows(boxes_all, query_idx)
        logits = gather_rows(out['attr_logits'], query_idx) if out['attr_logits'] is not None else None
        if context is not None:
            context['det.queries'] = out['queries']
            context['det.boxes'] = boxes_all
            context['det.index'] = query_idx
        return fixed_detections(self, boxes, scores, labels, logits)

    predict = predict_kept  # decode's valid rows, per sample
