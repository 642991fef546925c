"""Steps both detection heads share: the attribute loss, which top-k boxes to keep, their attributes."""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch
import torch.nn.functional as F

from ...constants import ATTRIBUTES, DEFAULT_ATTRIBUTE

__all__ = ['attribute_tables', 'attribute_loss', 'keep_boxes', 'family_attributes', 'gather_rows',
           'split_valid', 'fixed_detections', 'kept_detections', 'predict_kept']


def attribute_tables(classes: Sequence[str]) -> Tuple[torch.Tensor, torch.Tensor]:
    """(n_cls, n_attr) bool: the attributes sharing the prefix of each class's default attribute
    (``vehicle.*``, ``cycle.*``, ``pedestrian.*``), and (n_cls,) that default's index (-1: none)."""
    mask = torch.zeros(len(classes), len(ATTRIBUTES), dtype=torch.bool)
    defaults = torch.full((len(classes),), -1, dtype=torch.long)
    for i, name in enumerate(classes):  # 10 classes, once at construction
        default = DEFAULT_ATTRIBUTE.get(name, '')
        if default:
            prefix = default.split('.')[0]
            mask[i] = torch.tensor([a.split('.')[0] == prefix for a in ATTRIBUTES])
            defaults[i] = ATTRIBUTES.index(default)
    return mask, defaults


def attribute_loss(logits: torch.Tensor, batch: dict, assign, weight: float, anchor: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the assigned predictions' attribute logits (P, n_attr), in assignment order,
    against their GT's ``gt_attrs`` where >= 0; a zero that keeps ``anchor`` in the graph otherwise."""
    gt_attrs = batch.get('gt_attrs')
    if gt_attrs is None:
        return anchor.sum() * 0.0
    target = torch.cat([gt_attrs[i][g] for i, (_, g) in enumerate(assign)])
    valid = target >= 0
    if not valid.any():
        return anchor.sum() * 0.0
    return weight * F.cross_entropy(logits[valid], target[valid])


def keep_boxes(boxes: torch.Tensor, scores: torch.Tensor, score_threshold: float,
               post_center_range: Optional[Sequence[float]]) -> torch.Tensor:
    """(..., K, 9) boxes, (..., K) scores -> (..., K) bool: above the threshold, centre inside the range."""
    keep = scores > score_threshold
    if post_center_range is not None:
        lo = boxes.new_tensor(post_center_range[:3])
        hi = boxes.new_tensor(post_center_range[3:6])
        keep = keep & ((boxes[..., :3] >= lo) & (boxes[..., :3] <= hi)).all(-1)
    return keep


def family_attributes(logits: Optional[torch.Tensor], labels: torch.Tensor, attr_mask: torch.Tensor,
                      default_attr: torch.Tensor) -> torch.Tensor:
    """(..., K, n_attr) logits or None, (..., K) labels -> the best attribute allowed for each box's class
    family (``attr_mask``), -1 for classes without attributes; None: the class defaults."""
    if logits is None:  # documented class defaults (constants.DEFAULT_ATTRIBUTE)
        return default_attr[labels]
    mask = attr_mask[labels]  # (K, n_attr)
    attrs = logits.masked_fill(~mask, float('-inf')).argmax(-1)
    return torch.where(mask.any(-1), attrs, torch.full_like(attrs, -1))


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x (B, N, ...) and index (B, K) -> x[b, index[b]] (B, K, ...); a ``gather`` (exports to ONNX)."""
    idx = index.view(*index.shape, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
    return torch.gather(x, 1, idx)


def split_valid(decoded: dict, keys: Sequence[str]) -> list:
    """Fixed-size ``decoded[key]`` (B, K, ...) and ``decoded['valid']`` (B, K) -> per sample dicts
    of the valid rows (the variable-length predictions of the output contract)."""
    valid = decoded['valid']
    return [{key: decoded[key][i][valid[i]] for key in keys} for i in range(valid.shape[0])]


def fixed_detections(head, boxes: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor,
                     attr_logits: Optional[torch.Tensor]) -> dict:
    """A detection head's ``decode`` outputs from its top-k (B, K, ...) picks: the attributes and the
    ``valid`` mask from the head's ``attr_mask``, ``default_attr``, ``score_threshold``, ``post_center_range``."""
    return dict(boxes=boxes.float(), scores=scores.float(), labels=labels,
                attrs=family_attributes(attr_logits, labels, head.attr_mask, head.default_attr),
                valid=keep_boxes(boxes, scores, head.score_threshold, head.post_center_range))


def kept_detections(decoded: dict, context: dict) -> list:
    """A detection head's ``predict`` from its ``decode``: per sample the valid boxes (K, 9), scores,
    labels, attrs; writes ``context['det.keep']``, the kept rows of ``det.index``."""
    context['det.keep'] = [index[ok] for index, ok in zip(context['det.index'], decoded['valid'])]
    return split_valid(decoded, ('boxes', 'scores', 'labels', 'attrs'))


@torch.no_grad()
def predict_kept(head, bev: torch.Tensor, batch: Optional[dict] = None, context: Optional[dict] = None) -> list:
    """``head.decode``'s valid rows -> per sample boxes (K, 9), scores, labels, attrs (a detection head's
    ``predict = predict_kept``)."""
    ctx = {} if context is None else context
    return kept_detections(head.decode(bev, batch, ctx), ctx)
