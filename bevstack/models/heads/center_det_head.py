"""CenterDetHead: dense 3D detection on the BEV map (CenterPoint, as in BEVDet / BEVDepth).

A small conv tower adds spatial context to the BEV; a per-class centre heatmap marks object
centres and a per-cell regression gives each cell's box (centre offset in the cell, log sizes,
z, sin/cos yaw, velocity). Training: Gaussian focal loss on the heatmap, L1 on the box code at
each GT's centre cell (no matching, every gradient is local), attribute cross-entropy there.
Inference: 3 x 3 max-pool NMS on the heatmap, top-k peaks, the boxes of their cells.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence, Tuple

import torch
import torch.nn as nn

from ...constants import ATTRIBUTES, DETECTION_CLASSES
from ...registry import HEADS
from ..utils.det_common import (attribute_loss, attribute_tables, fixed_detections,
                                gather_rows, predict_kept)
from ..utils.precision import PRECISIONS, conv_autocast
from ..utils.centre_heatmap import centre_cells, centre_heatmap, gaussian_focal_loss, top_peaks
from .det_head import DEFAULT_CODE_WEIGHTS

__all__ = ['CenterDetHead']

CELL_CODE = 10  # (off_x, off_y, log w, log l, z, log h, sin, cos, vx, vy); offsets in cells, in [0, 1)
_MAX_LOG_SIZE = 4.0  # exp(4) = 55 m: keeps an untrained regressor's sizes finite


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


def _branch(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(_conv_bn_relu(cin, cin), nn.Conv2d(cin, cout, 1))


@HEADS.register_module()
class CenterDetHead(nn.Module):
    """BEV (B, C, H, W) over ``pc_range`` -> boxes; the same ``det.*`` context as QuantifyDetHead.

    Context (read by the motion head): ``det.queries`` (B, H*W, C_mid) per-cell features,
    ``det.boxes`` (B, H*W, 9) per-cell boxes; ``det.assign`` (loss: (centre cell, GT index) per
    sample) or ``det.keep`` (predict: the cells of the returned boxes).
    """

    tracker_context = 'det'  # a tracker follows its predicted boxes and writes back under ``det.*``

    def __init__(self, pc_range: Sequence[float], in_channels: int = 256, mid_channels: int = 64,
                 num_convs: int = 2, class_names: Sequence[str] = DETECTION_CLASSES,
                 code_weights=DEFAULT_CODE_WEIGHTS, loss_heatmap_weight: float = 1.0,
                 loss_bbox_weight: float = 0.25, loss_attr_weight: float = 0.2, min_radius: int = 2,
                 min_overlap: float = 0.1, nms_kernel: int = 3, max_num: int = 300,
                 score_threshold: float = 0.0, post_center_range: Optional[Sequence[float]] = None,
                 with_attr: bool = True, velocity_from_flow: bool = False, flow_seconds: float = 0.5,
                 loss_flow_weight: float = 0.2, conv_precision: Optional[str] = None):
        super().__init__()
        if len(pc_range) != 6:
            raise ValueError(f'CenterDetHead: pc_range must be (x_min, y_min, z_min, x_max, y_max, z_max), '
                             f'got {pc_range!r}')
        if len(code_weights) != CELL_CODE:
            raise ValueError(f'CenterDetHead: code_weights needs {CELL_CODE} numbers, got {code_weights!r}')
        if nms_kernel % 2 != 1:
            raise ValueError(f'CenterDetHead: nms_kernel must be odd, got {nms_kernel}')
        self.pc_range = tuple(float(v) for v in pc_range)
        self.num_classes = len(class_names)
        self.loss_weights = dict(heatmap=loss_heatmap_weight, bbox=loss_bbox_weight, attr=loss_attr_weight)
        self.min_radius, self.min_overlap, self.nms_kernel = min_radius, min_overlap, nms_kernel
        self.max_num, self.score_threshold, self.post_center_range = max_num, score_threshold, post_center_range
        # temporal models: velocity = the encoder's flow (batch['temporal']['flow'], cells moved in
        # flow_seconds) + the regressed residual; the flow itself is supervised with the GT velocity
        self.velocity_from_flow, self.flow_seconds = bool(velocity_from_flow), float(flow_seconds)
        self.loss_weights['flow'] = loss_flow_weight
        if conv_precision not in PRECISIONS:
            raise ValueError(f'CenterDetHead: conv_precision must be one of {PRECISIONS}, got {conv_precision!r}')
        # 'bf16': the 3 x 3 convs (tower and branches) under bfloat16 autocast where it is native; the
        # 1 x 1 output layers, the decoding and every loss stay fp32 (models/utils/precision.py)
        self.conv_precision = conv_precision
        layers = [_conv_bn_relu(in_channels if i == 0 else mid_channels, mid_channels) for i in range(num_convs)]
        self.tower = nn.Sequential(*layers) if layers else nn.Conv2d(in_channels, mid_channels, 1)
        self.heatmap = _branch(mid_channels, self.num_classes)
        nn.init.constant_(self.heatmap[-1].bias, -math.log((1 - 0.1) / 0.1))  # prior 0.1 (CenterPoint)
        self.regression = _branch(mid_channels, CELL_CODE)
        self.attr = nn.Conv2d(mid_channels, len(ATTRIBUTES), 1) if with_attr else None
        self.register_buffer('code_weights', torch.tensor(code_weights, dtype=torch.float32), persistent=False)
        attr_mask, default_attr = attribute_tables(class_names)
        self.register_buffer('attr_mask', attr_mask, persistent=False)
        self.register_buffer('default_attr', default_attr, persistent=False)

    @property
    def bev_range(self) -> Tuple[float, float, float, float]:
        r = self.pc_range
        return (r[0], r[1], r[3], r[4])

    # ------------------------------------------------------------------ forward
    def forward(self, bev: torch.Tensor) -> Dict[str, Optional[torch.Tensor]]:
        """bev (B, C, H, W) -> ``heat_logits`` (B, n_cls, H, W), ``reg`` (B, 10, H, W),
        ``attr_logits`` (B, n_attr, H, W) or None, ``feats`` (B, C_mid, H, W)."""
        with conv_autocast(self.conv_precision, bev.device, 'heads.det.conv_precision', 'the CenterDetHead convs'):
            feats = self.tower(bev)  # (B, C_mid, H, W)
            heat_mid, reg_mid = self.heatmap[0](feats), self.regression[0](feats)
        feats, heat_mid, reg_mid = feats.float(), heat_mid.float(), reg_mid.float()
        attr = self.attr(feats) if self.attr is not None else None
        return dict(heat_logits=self.heatmap[1](heat_mid), reg=self.regression[1](reg_mid), attr_logits=attr,
                    feats=feats)

    def flow_velocity(self, flow: torch.Tensor) -> torch.Tensor:
        """Flow (B, 2, H, W): where each cell's content was ``flow_seconds`` ago, in cells (rows ~ +x,
        cols ~ +y) -> the velocity (B, 2, H, W) in m/s that moved it here."""
        x_min, y_min, x_max, y_max = self.bev_range
        h, w = flow.shape[-2:]
        cell = flow.new_tensor([(x_max - x_min) / h, (y_max - y_min) / w])
        return -flow * cell[None, :, None, None] / self.flow_seconds

    def _outputs(self, bev: torch.Tensor, batch: Optional[dict]) -> Dict[str, Optional[torch.Tensor]]:
        """``forward`` plus, with ``velocity_from_flow``, the flow velocity added to the velocity code."""
        out = self(bev)
        if not self.velocity_from_flow:
            return out
        flow = ((batch or {}).get('temporal') or {}).get('flow')
        if flow is None:
            raise KeyError("CenterDetHead(velocity_from_flow=True) needs batch['temporal']['flow']: a "
                           "TemporalMultiTaskBEVDetector whose bev_encoder has motion=dict(type='BEVMotionCorrelation')")
        out['flow_vel'] = self.flow_velocity(flow.to(out['reg'].dtype))
        out['reg'] = torch.cat([out['reg'][:, :8], out['reg'][:, 8:] + out['flow_vel']], 1)
        return out

    def decode_cells(self, reg: torch.Tensor) -> torch.Tensor:
        """reg (B, 10, H, W) -> every cell's box (B, H*W, 9) in ego metres."""
        b, _, h, w = reg.shape
        x_min, y_min, x_max, y_max = self.bev_range
        rows = torch.arange(h, device=reg.device, dtype=reg.dtype).view(1, h, 1)
        cols = torch.arange(w, device=reg.device, dtype=reg.dtype).view(1, 1, w)
        x = x_min + (rows + reg[:, 0]) * ((x_max - x_min) / h)  # (B, H, W)
        y = y_min + (cols + reg[:, 1]) * ((y_max - y_min) / w)
        sizes = reg[:, [2, 3, 5]].clamp(max=_MAX_LOG_SIZE).exp()  # w, l, h
        yaw = torch.atan2(reg[:, 6], reg[:, 7])
        boxes = torch.stack([x, y, reg[:, 4], sizes[:, 0], sizes[:, 1], sizes[:, 2], yaw, reg[:, 8], reg[:, 9]], 1)
        return boxes.flatten(2).transpose(1, 2)  # (B, H*W, 9)

    # --------------------------------------------------------------------- loss
    def _cell_targets(self, boxes: torch.Tensor, grid_hw) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(M, 9) GT -> inside GT indices (M',), their centre cells (M',) and cell codes (M', 10)."""
        w = grid_hw[1]
        row, col, inside, pos = centre_cells(boxes, grid_hw, self.bev_range, with_position=True)
        idx = inside.nonzero().flatten()
        bx, row, col = boxes[idx], row[idx], col[idx]
        off_x, off_y = (pos[idx] - torch.stack([row, col], -1).to(pos.dtype)).unbind(-1)  # in [0, 1) cells
        log_size = bx[:, 3:6].clamp(min=1e-3).log()
        code = torch.stack([off_x, off_y, log_size[:, 0], log_size[:, 1], bx[:, 2], log_size[:, 2],
                            bx[:, 6].sin(), bx[:, 6].cos(), bx[:, 7], bx[:, 8]], -1)
        return idx, row * w + col, code

    def loss(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Heatmap focal loss + L1 on the GT centre cells' codes + attribute cross-entropy."""
        for key in ('gt_boxes', 'gt_labels'):
            if key not in batch:
                raise KeyError(f"CenterDetHead.loss: batch has no '{key}' (keys: {sorted(batch)})")
        out = self._outputs(bev, batch)
        heat, reg = out['heat_logits'], out['reg']
        grid = heat.shape[-2:]
        boxes = [bx.to(reg.dtype) for bx in batch['gt_boxes']]
        target_heat = torch.stack([centre_heatmap(bx, lb, self.num_classes, grid, self.bev_range, self.min_radius,
                                                  self.min_overlap) for bx, lb in zip(boxes, batch['gt_labels'])])
        assign, preds, codes = [], [], []
        for i, bx in enumerate(boxes):  # over the B samples; each is vectorised over its boxes
            gt_idx, cells, code = self._cell_targets(bx, grid)
            assign.append((cells, gt_idx))
            preds.append(reg[i].flatten(1)[:, cells].T)  # (M', 10)
            codes.append(code)
        pred, code = torch.cat(preds), torch.cat(codes)
        num = max(float(code.shape[0]), 1.0)
        weight = self.code_weights * torch.isfinite(code).to(code.dtype)  # no velocity -> no penalty
        losses = dict(loss_heatmap=self.loss_weights['heatmap'] * gaussian_focal_loss(heat, target_heat),
                      loss_bbox=self.loss_weights['bbox'] * ((pred - torch.nan_to_num(code)).abs() * weight).sum() / num)
        if out['attr_logits'] is not None:
            losses['loss_attr'] = self._attr_loss(out['attr_logits'], batch, assign)
        if 'flow_vel' in out:
            losses['loss_flow'] = self._flow_loss(out['flow_vel'], batch, assign, codes)
        if context is not None:
            context['det.queries'] = out['feats'].flatten(2).transpose(1, 2)
            context['det.boxes'] = self.decode_cells(reg)
            context['det.assign'] = assign
        return losses

    def _flow_loss(self, flow_vel: torch.Tensor, batch: dict, assign, codes) -> torch.Tensor:
        """L1 (m/s) of the flow velocity at the GT centre cells, for GTs with a velocity in samples
        that have a previous frame."""
        has_prev = batch['temporal']['hist_valid'][:, -1].bool()
        pred = torch.cat([flow_vel[i].flatten(1)[:, cells].T for i, (cells, _) in enumerate(assign)])  # (M, 2)
        target = torch.cat([code[:, 8:10] for code in codes])
        counts = torch.tensor([len(code) for code in codes], device=has_prev.device)
        ok = torch.isfinite(target).all(-1) & has_prev.repeat_interleave(counts)
        if not ok.any():
            return flow_vel.sum() * 0.0
        return self.loss_weights['flow'] * (pred[ok] - target[ok]).abs().sum(-1).mean()

    def _attr_loss(self, attr_logits: torch.Tensor, batch: dict, assign) -> torch.Tensor:
        """Cross-entropy on the assigned predictions whose GT has an attribute (gt_attrs >= 0)."""
        logits = torch.cat([attr_logits[i].flatten(1)[:, cells].T for i, (cells, _) in enumerate(assign)])
        return attribute_loss(logits, batch, assign, self.loss_weights['attr'], attr_logits)

    # ------------------------------------------------------------------ predict
    def decode(self, bev: torch.Tensor, batch: Optional[dict] = None,
               context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Fixed size, tensors only (the exported graph's outputs): the top ``max_num`` heatmap peaks'
        ``boxes`` (B, K, 9), ``scores``, ``labels``, ``attrs`` (B, K) and ``valid`` (B, K) (above the
        threshold, inside ``post_center_range``); writes ``det.index`` (B, K), the peaks' cells."""
        out = self._outputs(bev, batch)
        scores, labels, cells = top_peaks(out['heat_logits'].sigmoid(), self.max_num, self.nms_kernel)  # (B, K)
        boxes_all = self.decode_cells(out['reg'])  # (B, H*W, 9)
        boxes = gather_rows(boxes_all, cells)
        logits = out['attr_logits']
        logits = gather_rows(logits.flatten(2).transpose(1, 2), cells) if logits is not None else None
        if context is not None:
            context['det.queries'] = out['feats'].flatten(2).transpose(1, 2)
            context['det.boxes'] = boxes_all
            context['det.index'] = cells
        return fixed_detections(self, boxes, scores, labels, logits)

    predict = predict_kept  # decode's valid rows, per sample
