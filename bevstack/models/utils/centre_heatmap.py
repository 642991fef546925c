"""Centre heatmaps (CenterPoint): Gaussian targets per class, their focal loss and peak picking.

Shared by the dense ``CenterDetHead`` and the decoder's ``HeatmapQueryInit``. Rasters follow
docs/architecture.md: rows along +x from ``x_min``, columns along +y from ``y_min``.
"""
from __future__ import annotations

from typing import Sequence, Tuple

import torch
import torch.nn.functional as F

__all__ = ['gaussian_radius', 'centre_cells', 'centre_heatmap', 'gaussian_focal_loss', 'top_peaks']


def gaussian_radius(length: torch.Tensor, width: torch.Tensor, min_overlap: float = 0.1) -> torch.Tensor:
    """Radius (cells) within which a shifted box keeps IoU >= ``min_overlap`` with the GT.

    The three cases of CornerNet (Law & Deng, ECCV 2018), as used by CenterPoint's heatmaps;
    vectorised over boxes.
    """
    h, w = length, width
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + torch.sqrt(b1 ** 2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + torch.sqrt(b2 ** 2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + torch.sqrt(b3 ** 2 - 4 * a3 * c3)) / 2
    return torch.minimum(torch.minimum(r1, r2), r3)


def centre_heatmap(boxes: torch.Tensor, labels: torch.Tensor, num_classes: int, grid_hw: Sequence[int],
                   bev_range: Sequence[float], min_radius: int = 2, min_overlap: float = 0.1) -> torch.Tensor:
    """(M, >=6) ego boxes + (M,) labels -> (n_cls, H, W) Gaussian targets, exactly 1 at each centre cell.

    Rows run along +x from ``x_min``, columns along +y from ``y_min`` (docs/architecture.md).
    Each Gaussian has sigma = (2r + 1) / 6 and is cut at the radius r (CenterPoint).
    """
    h, w = grid_hw
    x_min, y_min, x_max, y_max = bev_range
    heat = boxes.new_zeros(num_classes, h, w)
    if boxes.shape[0] == 0:
        return heat
    cell_x, cell_y = (x_max - x_min) / h, (y_max - y_min) / w
    row, col, inside = centre_cells(boxes, grid_hw, bev_range)
    row, col = row[inside].to(boxes.dtype), col[inside].to(boxes.dtype)
    lab, box = labels[inside], boxes[inside]
    if row.numel() == 0:
        return heat
    radius = gaussian_radius(box[:, 4] / cell_x, box[:, 3] / cell_y, min_overlap)  # (l, w) in cells
    radius = radius.floor().clamp(min=min_radius)  # (M,)
    sigma = (2 * radius + 1) / 6
    rows = torch.arange(h, device=boxes.device, dtype=boxes.dtype)
    cols = torch.arange(w, device=boxes.device, dtype=boxes.dtype)
    dr = rows[None, :, None] - row[:, None, None]  # (M, H, 1)
    dc = cols[None, None, :] - col[:, None, None]  # (M, 1, W)
    gauss = torch.exp(-(dr ** 2 + dc ** 2) / (2 * sigma[:, None, None] ** 2))  # (M, H, W)
    window = (dr.abs() <= radius[:, None, None]) & (dc.abs() <= radius[:, None, None])
    gauss = gauss * window
    index = lab.long()[:, None].expand(-1, h * w)  # per class: the max over its boxes' Gaussians
    return heat.view(num_classes, -1).scatter_reduce_(0, index, gauss.view(-1, h * w), 'amax').view_as(heat)


def gaussian_focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0,
                        gamma: float = 4.0) -> torch.Tensor:
    """Penalty-reduced focal loss (CornerNet / CenterNet) summed and divided by the number of peaks."""
    prob = logits.sigmoid().clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).to(logits.dtype)
    pos_loss = -F.logsigmoid(logits) * (1 - prob).pow(alpha) * pos
    neg_loss = -F.logsigmoid(-logits) * prob.pow(alpha) * (1 - target).pow(gamma) * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def centre_cells(boxes: torch.Tensor, grid_hw: Sequence[int], bev_range: Sequence[float],
                 with_position: bool = False):
    """(M, >=2) ego boxes -> integer (row, col) of each centre's cell (M,) x 2 and an inside mask (M,);
    with ``with_position`` also the continuous (row, col) grid position (M, 2) they were floored from."""
    h, w = grid_hw
    x_min, y_min, x_max, y_max = bev_range
    pos = torch.stack([(boxes[:, 0] - x_min) * (h / (x_max - x_min)),
                       (boxes[:, 1] - y_min) * (w / (y_max - y_min))], -1)  # (M, 2) in cells
    row, col = pos.floor().unbind(-1)
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    out = (row.long(), col.long(), inside)
    return out + (pos,) if with_position else out


def top_peaks(heat: torch.Tensor, k: int, kernel: int = 3) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, n_cls, H, W) probabilities -> the k strongest local maxima (``kernel`` x ``kernel`` NMS):
    scores (B, k), labels (B, k) and flat cell indices row * W + col (B, k)."""
    pooled = F.max_pool2d(heat, kernel, stride=1, padding=kernel // 2)
    peaks = heat * (heat == pooled)
    hw = heat.shape[-2] * heat.shape[-1]
    scores, flat = peaks.flatten(1).topk(min(k, peaks[0].numel()), dim=1)
    return scores, flat // hw, flat % hw
