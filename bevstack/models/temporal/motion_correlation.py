"""BEVMotionCorrelation: a local correlation between the current BEV and the newest aligned one.

A moving object's features sit a few cells away from where they were 0.5 s earlier (a car at
10 m/s moves ~5 cells of 1 m). A deformable attention has to *learn* offsets that large; a cost
volume states them: for every cell, the cosine similarity of its feature with the previous
frame's features at each displacement of a window (every ``stride`` cells out to ``max_disp``) (FlowNet's correlation layer,
Dosovitskiy et al. 2015). The volume, plus its soft-argmax displacement (cells), goes through
two 1x1 layers whose last starts at zero, and is added to the fused BEV: the velocity regression
reads the motion, and a freshly added module leaves the model's output unchanged. The flow is also
returned (``batch['temporal']['flow']``): CenterDetHead(velocity_from_flow=True) turns it into a
velocity prior and supervises it with the GT velocity.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import ENCODERS
from .fusion import pointwise_linear

__all__ = ['BEVMotionCorrelation', 'local_correlation']


def local_correlation(cur: torch.Tensor, prev: torch.Tensor, max_disp: int, stride: int = 1) -> torch.Tensor:
    """cur, prev (B, C, H, W) -> (B, D, H, W): sum_c cur[c, r, q] * prev[c, r + dr, q + dq] for
    dr, dq in range(-max_disp, max_disp + 1, stride), dr-major; zeros outside the raster.
    One product per displacement (D small tensors instead of one (B, C, D, H, W) unfold, which
    stays out of cache); without autograd the products and sums reuse two buffers (``out=``)."""
    d, (h, w) = max_disp, cur.shape[-2:]
    padded = F.pad(prev, (d, d, d, d))  # (B, C, H + 2d, W + 2d)
    shifts = [(i, j) for i in range(0, 2 * d + 1, stride) for j in range(0, 2 * d + 1, stride)]
    # a trace records no ``out=`` writes into slices: the exported graph takes the stacked form too
    if torch.jit.is_tracing() or (torch.is_grad_enabled() and (cur.requires_grad or prev.requires_grad)):
        return torch.stack([(cur * padded[:, :, i:i + h, j:j + w]).sum(1) for i, j in shifts], 1)
    out = cur.new_empty(cur.shape[0], len(shifts), h, w)
    prod = torch.empty_like(cur)
    for k, (i, j) in enumerate(shifts):
        torch.sum(torch.mul(cur, padded[:, :, i:i + h, j:j + w], out=prod), 1, out=out[:, k])
    return out


@ENCODERS.register_module()
class BEVMotionCorrelation(nn.Module):
    """(cur (B, C, H, W), newest aligned previous BEV (B, C, H, W), valid (B,)) -> motion features
    (B, C, H, W) and the flow (B, 2, H, W): where each cell's content was, in cells (rows, cols)
    from the cell (zeros for a sample without a previous frame)."""

    def __init__(self, embed_dims: int = 256, corr_dims: int = 16, max_disp: int = 6, stride: int = 3,
                 hidden_dims: int = 32, temperature: float = 0.1):
        super().__init__()
        if max_disp < 1 or stride < 1 or max_disp % stride:
            raise ValueError(f'BEVMotionCorrelation: max_disp ({max_disp}) must be a positive multiple of '
                             f'stride ({stride}) cells')
        self.embed_dims, self.temperature = embed_dims, float(temperature)
        self.max_disp, self.stride = int(max_disp), int(stride)
        self.key_proj = nn.Linear(embed_dims, corr_dims)  # shared by both frames: a metric space
        n_disp = (2 * max_disp // stride + 1) ** 2
        self.hidden = nn.Linear(n_disp + 2, hidden_dims)
        self.out = nn.Linear(hidden_dims, embed_dims)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        span = torch.arange(-max_disp, max_disp + 1, stride, dtype=torch.float32)
        disp = torch.stack(torch.meshgrid(span, span, indexing='ij'), -1).reshape(-1, 2)  # (D, 2) (dr, dq)
        self.register_buffer('displacements', disp, persistent=False)

    def _keys(self, bev: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> unit-length keys (B, C_k, H, W)."""
        keys = pointwise_linear(self.key_proj, bev.flatten(2)).view(bev.shape[0], -1, *bev.shape[2:])
        # = F.normalize(keys, dim=1) (eps 1e-12), whose norm over a non-inner dim is a slow CPU kernel
        return keys / keys.square().sum(1, keepdim=True).sqrt().clamp_min(1e-12)

    def flow(self, corr: torch.Tensor) -> torch.Tensor:
        """Correlation (B, D, N) -> soft-argmax displacement (B, 2, N) in cells (rows, cols)."""
        prob = (corr / self.temperature).softmax(1)
        return torch.matmul(self.displacements.t().to(prob.dtype), prob)

    def forward(self, cur: torch.Tensor, prev_aligned: torch.Tensor, valid: torch.Tensor,
                residual: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """-> (motion features, or ``residual`` + them when given (one tensor fewer), flow)."""
        if cur.shape != prev_aligned.shape or cur.ndim != 4 or valid.shape != cur.shape[:1]:
            raise ValueError(f'BEVMotionCorrelation: expected cur and prev (B, C, H, W) and valid (B,), got '
                             f'{tuple(cur.shape)}, {tuple(prev_aligned.shape)} and {tuple(valid.shape)}')
        corr = local_correlation(self._keys(cur), self._keys(prev_aligned), self.max_disp, self.stride)
        corr = corr.flatten(2)  # (B, D, N)
        flow = self.flow(corr)  # (B, 2, N) cells
        # hidden(cat([corr, flow / max_disp])) without materialising the concat (B, D + 2, N)
        n_disp, b = corr.shape[1], cur.shape[0]
        weight = self.hidden.weight  # (hidden, D + 2)
        hidden = torch.baddbmm(self.hidden.bias[None, :, None], weight[None, :, :n_disp].expand(b, -1, -1), corr)
        hidden = torch.baddbmm(hidden, weight[None, :, n_disp:].expand(b, -1, -1), flow, alpha=1.0 / self.max_disp)
        keep = valid.to(cur.dtype)  # (B,): a sample without a previous frame gets no motion
        act = torch.relu_(hidden) * keep[:, None, None]  # out(act) * keep = W (act * keep) + b * keep
        bias = (self.out.bias[None] * keep[:, None])[:, :, None]  # (B, C, 1)
        weight_out = self.out.weight[None].expand(b, -1, -1)
        if residual is None:
            motion = torch.baddbmm(bias, weight_out, act)
        else:
            motion = torch.baddbmm(residual.flatten(2), weight_out, act).add_(bias)
        return motion.view_as(cur), flow.view(b, 2, *cur.shape[2:]) * keep[:, None, None, None]
