"""ElevationBinHead: per-cell max-ground elevation as a class over height bins (seed 000 Fig. 2:
softmax, most likely bin); default 30 bins of 0.2 m over [-3, 3) m relative to the camera.
Cross-entropy on valid cells (finite ``gt_elev``), GT outside the bins clamped to the end bins and
counted (``n_clamped`` in the loss dict).  Prediction (``decode``): ``'argmax'`` the most likely
bin's centre (the seed), ``'expectation'`` the mean over bin centres, ``'median'`` the centre of the
bin where the cumulative softmax reaches 1/2 (the point that minimises the expected absolute error,
i.e. the MAE the seed's Table II reports, if the softmax is calibrated), ``'quantile'`` where it reaches
``quantile`` (below 1/2: the model's mass above the floor is over-confident, so a lower quantile pays less
for false obstacles; chosen on a val split).  Dense or SparseBEV input as SemanticBEVHead.

Put the dominant height on a bin *centre*: the robot rig's floor is at -0.6 m (camera 0.6 m up), an
edge of the default bins, so even a perfect argmax classifier is 0.1 m off on every floor cell
(docs/experiments/semelev_elevation.md); the tiny configs use 31 bins over [-3.1, 3.1)."""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import HEADS
from ..utils import sparse_conv
from ..utils.sparse_bev import SparseBEV
from .semantic_bev_head import IGNORE, cell_scores, conv_tower, dense_only, masked_target, stacked

DECODES = ('argmax', 'expectation', 'median', 'quantile')


@HEADS.register_module()
class ElevationBinHead(nn.Module):
    """bev (B, C, H, W) -> bin logits (B, n_bins, H, W); GT ``batch['gt_elev']`` (B, H, W) m, NaN = invalid.
    ``expectation=True`` is the older spelling of ``decode='expectation'``."""

    def __init__(self, in_channels: int, z_range: Sequence[float] = (-3.0, 3.0), n_bins: int = 30,
                 mid_channels: int = 64, expectation: bool = False, loss_weight: float = 1.0,
                 decode: Optional[str] = None, quantile: float = 0.5):
        super().__init__()
        lo, hi = float(z_range[0]), float(z_range[1])
        if not hi > lo or n_bins < 2:
            raise ValueError(f'ElevationBinHead: z_range={tuple(z_range)} must be increasing and n_bins={n_bins} >= 2')
        decode = decode if decode is not None else ('expectation' if expectation else 'argmax')
        if decode not in DECODES:
            raise ValueError(f'ElevationBinHead: decode={decode!r}; use one of {DECODES}')
        if not 0.0 < quantile < 1.0:
            raise ValueError(f'ElevationBinHead: quantile={quantile!r} must lie in (0, 1) (model.heads.elev.quantile)')
        self.quantile = float(quantile)
        self.lo, self.width, self.n_bins = lo, (hi - lo) / n_bins, int(n_bins)
        self.decode_mode, self.loss_weight = decode, float(loss_weight)
        self.register_buffer('centres', lo + (torch.arange(n_bins, dtype=torch.float32) + 0.5) * self.width,
                             persistent=False)
        self.tower = conv_tower(in_channels, mid_channels, self.n_bins)

    @property
    def expectation(self) -> bool:
        return self.decode_mode == 'expectation'

    @expectation.setter
    def expectation(self, value: bool) -> None:
        self.decode_mode = 'expectation' if value else 'argmax'

    def forward(self, bev):
        return sparse_conv.run(self.tower, bev) if isinstance(bev, SparseBEV) else self.tower(bev)

    def bin_targets(self, elev: torch.Tensor):
        """(B, H, W) metres -> bin index (255 where NaN) and the number of valid cells clamped."""
        valid = torch.isfinite(elev)
        raw = torch.floor((torch.nan_to_num(elev) - self.lo) / self.width).long()
        clamped = valid & ((raw < 0) | (raw >= self.n_bins))
        idx = raw.clamp(0, self.n_bins - 1)
        return torch.where(valid, idx, torch.full_like(idx, IGNORE)), int(clamped.sum())

    def decode(self, logits: torch.Tensor) -> torch.Tensor:
        """(B, n_bins, H, W) -> (B, H, W) metres."""
        if self.decode_mode == 'expectation':
            return torch.einsum('bkhw,k->bhw', logits.softmax(1), self.centres)
        if self.decode_mode in ('median', 'quantile'):  # the first bin whose cumulative probability reaches q
            q = 0.5 if self.decode_mode == 'median' else self.quantile
            below = (logits.softmax(1).cumsum(1) < q).sum(1)
            return self.centres[below.clamp(max=self.n_bins - 1)]
        return self.centres[logits.argmax(1)]

    def loss(self, bev, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        logits = self(bev)
        gt = stacked(batch, 'gt_elev', 'ElevationBinHead').to(bev.device)
        target, n_clamped = self.bin_targets(gt.float())  # counted over the whole map
        scores, target = cell_scores(logits, masked_target(target, context), 'ElevationBinHead (gt_elev)')
        out = {'n_clamped': torch.tensor(float(n_clamped))}
        if not (target != IGNORE).any():
            out['loss_elev'] = scores.sum() * 0.0
            return out
        out['loss_elev'] = F.cross_entropy(scores, target, ignore_index=IGNORE) * self.loss_weight
        return out

    @torch.no_grad()
    def predict(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> List[dict]:
        dense_only(bev, 'ElevationBinHead')
        return [{'elev': e} for e in self.decode(self(bev))]
