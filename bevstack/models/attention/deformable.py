"""Multi-scale deformable sampling in pure torch (``F.grid_sample``), no compiled ops.

Locations are normalised image coordinates in [0, 1]: (x, y) = (u / W, v / H) with pixel
(i, j) covering [j, j+1) x [i, i+1), i.e. pixel centres at ((j + 0.5) / W, (i + 0.5) / H);
samples outside the map read zeros.
"""
from typing import List, Sequence

import torch
import torch.nn.functional as F


def ms_deform_sample(values: Sequence[torch.Tensor], locations: torch.Tensor,
                     weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear samples summed over levels and points.

    values:    per level (B, M, D, H_l, W_l)  features split into M heads of D channels
    locations: (B, Q, M, L, P, 2)             normalised (x, y) in [0, 1]
    weights:   (B, Q, M, L, P)
    returns    (B, Q, M * D)
    """
    b, q, m, num_levels, p, _ = locations.shape
    if len(values) != num_levels:
        raise ValueError(f'ms_deform_sample: {len(values)} value levels but locations have '
                         f'{num_levels}')
    # sampled in float32: half-precision locations would be off by up to ~W / 256 pixels
    out_dtype = torch.promote_types(values[0].dtype, torch.float32)
    grids = 2.0 * locations.to(out_dtype) - 1.0  # grid_sample's [-1, 1] with align_corners=False
    weights = weights.to(out_dtype)
    out = None
    for lvl, value in enumerate(values):
        d = value.shape[2]
        grid = grids[:, :, :, lvl].permute(0, 2, 1, 3, 4).reshape(b * m, q, p, 2).contiguous()  # (BM, Q, P, 2)
        sampled = F.grid_sample(value.flatten(0, 1).to(out_dtype), grid, mode='bilinear',
                                padding_mode='zeros', align_corners=False)  # (BM, D, Q, P)
        w = weights[:, :, :, lvl].permute(0, 2, 1, 3).reshape(b * m, 1, q, p)  # (BM, 1, Q, P)
        level_out = (sampled * w).sum(-1)  # (BM, D, Q)
        out = level_out if out is None else out + level_out
    return out.view(b, m, d, q).permute(0, 3, 1, 2).reshape(b, q, m * d).to(values[0].dtype)


def bilinear_sample_reference(value: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """One bilinear sample of (D, H, W) at normalised (x, y), written out point by point.

    The slow reference that ``ms_deform_sample`` is tested against.
    """
    _, height, width = value.shape
    px, py = x * width - 0.5, y * height - 0.5  # continuous index, pixel centres at integers
    x0, y0 = int(torch.floor(torch.tensor(px))), int(torch.floor(torch.tensor(py)))
    out = torch.zeros(value.shape[0], dtype=value.dtype)
    for yi in (y0, y0 + 1):
        for xi in (x0, x0 + 1):
            if 0 <= xi < width and 0 <= yi < height:
                wgt = (1 - abs(px - xi)) * (1 - abs(py - yi))
                out = out + wgt * value[:, yi, xi]
    return out


def ms_deform_sample_reference(values: List[torch.Tensor], locations: torch.Tensor,
                               weights: torch.Tensor) -> torch.Tensor:
    """Brute-force ``ms_deform_sample``: Python loops over every batch, query, head, level, point."""
    b, q, m, num_levels, p, _ = locations.shape
    d = values[0].shape[2]
    out = torch.zeros(b, q, m, d, dtype=values[0].dtype)
    for bi in range(b):
        for qi in range(q):
            for mi in range(m):
                for li in range(num_levels):
                    for pi in range(p):
                        x, y = locations[bi, qi, mi, li, pi].tolist()
                        sample = bilinear_sample_reference(values[li][bi, mi], x, y)
                        out[bi, qi, mi] += weights[bi, qi, mi, li, pi] * sample
    return out.reshape(b, q, m * d)
