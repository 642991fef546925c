"""CoarseFineSampler: which BEV cells a sparse view transform computes (PointBeV, Chambon et al.
2024; defaults of valeoai/PointBeV configs/model/PointBeV.yaml: N_coarse 2500, N_fine 2500,
N_anchor 100, patch 9, dense at validation).

coarse: `dense` (every cell), `rnd_pillars` (uniform random cells), `regular_pillars` (a regular
lattice with a random offset), `lidar` (cells holding LiDAR returns first, random fill).
fine: the top-`n_anchor` coarse cells by score, dilated by a `fine_patch_size`^2 window, capped at
`n_fine` (random subset) and filled with random other cells up to `n_fine`.  Indices are flat
(row * W + col) in bevstack's [row, col] raster, unique per sample."""
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...config.errors import ConfigError
from ...registry import ENCODERS

COARSE_MODES = ('dense', 'rnd_pillars', 'regular_pillars', 'lidar')


def _random_fill(chosen: torch.Tensor, n: int, generator=None) -> torch.Tensor:
    """(B, HW) bool -> (B, n) indices: `n` of the chosen cells (random if more), then random others."""
    b, hw = chosen.shape
    noise = torch.rand(b, hw, generator=generator, device=chosen.device)
    return torch.topk(noise + 2.0 * chosen.float(), n, dim=1).indices  # chosen cells rank first


@ENCODERS.register_module()
class CoarseFineSampler(nn.Module):
    """Sampling plan of a BEV grid `bev_size` (H, W); no parameters."""

    def __init__(self, bev_size: Sequence[int], n_coarse: int = 2500, n_fine: int = 2500, n_anchor: int = 100,
                 fine_patch_size: int = 9, coarse_mode: str = 'rnd_pillars', val_mode: str = 'dense'):
        super().__init__()
        self.bev_size = (int(bev_size[0]), int(bev_size[1]))
        hw = self.bev_size[0] * self.bev_size[1]
        for key, mode in (('coarse_mode', coarse_mode), ('val_mode', val_mode)):
            if mode not in COARSE_MODES:
                raise ConfigError(f'CoarseFineSampler: {key}={mode!r}: expected one of {COARSE_MODES}')
        for key, n in (('n_coarse', n_coarse), ('n_fine', n_fine), ('n_anchor', n_anchor)):
            if not 1 <= int(n) <= hw:
                raise ConfigError(f'CoarseFineSampler: {key}={n} must be in [1, H*W = {hw}] for bev_size {self.bev_size}')
        if n_anchor > n_coarse:
            raise ConfigError(f'CoarseFineSampler: n_anchor={n_anchor} > n_coarse={n_coarse}')
        if fine_patch_size < 1 or fine_patch_size % 2 == 0:
            raise ConfigError(f'CoarseFineSampler: fine_patch_size={fine_patch_size} must be an odd integer >= 1')
        self.n_coarse, self.n_fine, self.n_anchor = int(n_coarse), int(n_fine), int(n_anchor)
        self.fine_patch_size, self.coarse_mode, self.val_mode = int(fine_patch_size), coarse_mode, val_mode

    def coarse(self, batch_size: int, device=None, training: bool = True, lidar_mask: Optional[torch.Tensor] = None,
               generator=None) -> torch.Tensor:
        """(B, N) flat cell indices of the coarse pass (N = H*W when dense)."""
        h, w = self.bev_size
        mode = self.coarse_mode if training else self.val_mode
        if mode == 'dense':
            return torch.arange(h * w, device=device).expand(batch_size, -1)
        if mode == 'rnd_pillars':
            return _random_fill(torch.zeros(batch_size, h * w, dtype=torch.bool, device=device), self.n_coarse, generator)
        if mode == 'regular_pillars':
            step = max(1, int(math.floor(math.sqrt(h * w / self.n_coarse))))
            off = torch.randint(0, step, (batch_size, 2), generator=generator).to(device)
            rows = torch.arange(h, device=device)[None] % step == off[:, :1]
            cols = torch.arange(w, device=device)[None] % step == off[:, 1:]
            lattice = (rows[:, :, None] & cols[:, None, :]).flatten(1)
            return _random_fill(lattice, self.n_coarse, generator)
        if lidar_mask is None:
            raise ValueError("CoarseFineSampler: coarse_mode='lidar' needs the batch's LiDAR BEV mask (B, H, W)")
        return _random_fill(lidar_mask.to(device).flatten(1).bool(), self.n_coarse, generator)

    def fine_mask(self, scores: torch.Tensor, coarse_idx: torch.Tensor) -> torch.Tensor:
        """(B, H*W) bool: the `fine_patch_size` windows around the top-`n_anchor` coarse cells.
        `scores` (B, N) are the anchor scores of the coarse cells `coarse_idx` (B, N)."""
        h, w = self.bev_size
        top = torch.topk(scores, min(self.n_anchor, scores.shape[1]), dim=1).indices
        anchors = torch.zeros(scores.shape[0], h * w, device=scores.device)
        anchors.scatter_(1, torch.gather(coarse_idx, 1, top), 1.0)
        k = self.fine_patch_size
        return F.max_pool2d(anchors.view(-1, 1, h, w), k, stride=1, padding=k // 2).flatten(1) > 0

    def fine(self, scores: torch.Tensor, coarse_idx: torch.Tensor, generator=None) -> torch.Tensor:
        """(B, n_fine) flat indices of the fine pass."""
        return _random_fill(self.fine_mask(scores, coarse_idx), self.n_fine, generator)
