"""Class-weighted cross-entropy with ENet weights w_i = 1 / ln(c + p_i) (drivable segmentation).

ENet (Paszke et al. 2016; davidtvs/PyTorch-ENet ``data/utils.py`` ``enet_weighing``), c = 1.02,
p_i = n_i / sum n over the train split. The loss is -sum_i w_i y_i log x_i (the seed's Eq. 1 drops
the minus), averaged with the weights of the target pixels (torch's weighted mean).
"""
from __future__ import annotations

import importlib
import warnings
from typing import Optional, Sequence, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ...registry import LOSSES

ENET_C = 1.02


def enet_class_weights(counts: Sequence[float], c: float = ENET_C) -> np.ndarray:
    """ENet weights from per-class pixel counts; an absent class gets 1 / ln(c) with a warning."""
    counts = np.asarray(counts, dtype=np.float64)
    if counts.ndim != 1 or (counts < 0).any() or counts.sum() <= 0:
        raise ValueError(f'enet_class_weights: counts must be non-negative per-class pixel counts '
                         f'with a positive sum, got {counts.tolist()}')
    absent = np.nonzero(counts == 0)[0]
    if len(absent):
        warnings.warn(f'classes {absent.tolist()} have no pixel in the counted split: their ENet '
                      f'weight is 1 / ln({c}) = {1 / np.log(c):.1f}')
    return 1.0 / np.log(c + counts / counts.sum())


def _resolve_counts(class_counts) -> Sequence[float]:
    """A list of counts, or dict(type='module:function', **kwargs) computing them (e.g. over a
    dataset's train split, cached there); imported lazily so models do not import datasets."""
    if not isinstance(class_counts, dict):
        return class_counts
    spec = dict(class_counts)
    mod, _, fn = spec.pop('type', 'bevstack.datasets.offroad_seg:label_counts').partition(':')
    return getattr(importlib.import_module(mod), fn)(**spec)


@LOSSES.register_module()
class WeightedCrossEntropyLoss(nn.Module):
    """CE over (B, C, H, W) logits vs (B, H, W) labels; ``class_weight``: None, a list, or 'enet'
    (with ``class_counts``: a list of pixel counts, or a dict naming the function that counts)."""

    def __init__(self, class_weight: Union[None, str, Sequence[float]] = None, class_counts=None,
                 num_classes: Optional[int] = None, ignore_index: int = 255, loss_weight: float = 1.0):
        super().__init__()
        self.ignore_index, self.loss_weight = ignore_index, loss_weight
        self._class_counts = class_counts
        weight = None
        if isinstance(class_weight, str):
            if class_weight != 'enet':
                raise ValueError(f"WeightedCrossEntropyLoss: class_weight must be None, a list or 'enet', "
                                 f'got {class_weight!r}')
        elif class_weight is not None:
            weight = torch.tensor(class_weight, dtype=torch.float32)
        self.enet = class_weight == 'enet'
        self.register_buffer('weight', weight if weight is not None else
                             torch.ones(num_classes or 0), persistent=self.enet)
        self._resolved = not self.enet

    def _ensure_weights(self) -> None:
        """Counted once, on first use (building a model for a test run needs no data)."""
        if self._resolved:
            return
        if self._class_counts is None:
            raise ValueError("WeightedCrossEntropyLoss: class_weight='enet' needs class_counts= (a list of "
                             'train pixel counts, or dict(type=..., data_root=..., ...) as '
                             'configs/_base_/datasets/offroad_seg.py sets) or a checkpoint holding the weights')
        w = enet_class_weights(_resolve_counts(self._class_counts))
        self.weight = torch.tensor(w, dtype=torch.float32, device=self.weight.device)
        self._resolved = True

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + 'weight'
        if self.enet and key in state_dict:  # a checkpoint carries the weights: no recount
            self.weight = torch.empty_like(state_dict[key])
            self._resolved = True
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        self._ensure_weights()
        weight = self.weight.to(logits) if self.weight.numel() else None
        if weight is not None and weight.numel() != logits.shape[1]:
            raise ValueError(f'WeightedCrossEntropyLoss: {weight.numel()} class weights for '
                             f'{logits.shape[1]} logit channels')
        valid = target != self.ignore_index
        if not valid.any():
            return logits.sum() * 0.0
        return self.loss_weight * F.cross_entropy(logits.float(), target, weight=weight,
                                                  ignore_index=self.ignore_index)
