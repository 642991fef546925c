"""Ego-motion alignment: warp a previous BEV feature map into the current ego frame.

A BEV raster is indexed ``[row, col]`` with row along +x from ``x_min`` and col along +y from
``y_min`` (docs/architecture.md).  The features of frame t-s live in that frame's (augmented) ego
frame; to compare them with frame t they are resampled at the current cells' centres moved into
the previous frame, so a static world point keeps its BEV cells.  The poses are the torch
counterparts of ``geometry.make_transform`` matrices (ego -> global, 4x4) and the BEV
augmentation ``meta['bev_aug']`` (ego -> augmented ego, ``geometry.bev_aug_matrix``).
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch
import torch.nn.functional as F


__all__ = ['pose_inverse', 'aug_ego2global', 'relative_pose', 'bev_cell_centers', 'warp_bev', 'normalised_cur2prev', 'grid_cur2prev',
           'points_cur2prev']


def _cofactor_inverse(m: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) inverse by the 2 x 2 sub-determinant (Laplace) expansion: elementwise ops only."""
    a = [[m[..., i, j] for j in range(4)] for i in range(4)]
    s = [a[0][0] * a[1][1] - a[1][0] * a[0][1], a[0][0] * a[1][2] - a[1][0] * a[0][2],
         a[0][0] * a[1][3] - a[1][0] * a[0][3], a[0][1] * a[1][2] - a[1][1] * a[0][2],
         a[0][1] * a[1][3] - a[1][1] * a[0][3], a[0][2] * a[1][3] - a[1][2] * a[0][3]]
    c = [a[2][0] * a[3][1] - a[3][0] * a[2][1], a[2][0] * a[3][2] - a[3][0] * a[2][2],
         a[2][0] * a[3][3] - a[3][0] * a[2][3], a[2][1] * a[3][2] - a[3][1] * a[2][2],
         a[2][1] * a[3][3] - a[3][1] * a[2][3], a[2][2] * a[3][3] - a[3][2] * a[2][3]]
    det = s[0] * c[5] - s[1] * c[4] + s[2] * c[3] + s[3] * c[2] - s[4] * c[1] + s[5] * c[0]
    adj = [[a[1][1] * c[5] - a[1][2] * c[4] + a[1][3] * c[3], -a[0][1] * c[5] + a[0][2] * c[4] - a[0][3] * c[3],
            a[3][1] * s[5] - a[3][2] * s[4] + a[3][3] * s[3], -a[2][1] * s[5] + a[2][2] * s[4] - a[2][3] * s[3]],
           [-a[1][0] * c[5] + a[1][2] * c[2] - a[1][3] * c[1], a[0][0] * c[5] - a[0][2] * c[2] + a[0][3] * c[1],
            -a[3][0] * s[5] + a[3][2] * s[2] - a[3][3] * s[1], a[2][0] * s[5] - a[2][2] * s[2] + a[2][3] * s[1]],
           [a[1][0] * c[4] - a[1][1] * c[2] + a[1][3] * c[0], -a[0][0] * c[4] + a[0][1] * c[2] - a[0][3] * c[0],
            a[3][0] * s[4] - a[3][1] * s[2] + a[3][3] * s[0], -a[2][0] * s[4] + a[2][1] * s[2] - a[2][3] * s[0]],
           [-a[1][0] * c[3] + a[1][1] * c[1] - a[1][2] * c[0], a[0][0] * c[3] - a[0][1] * c[1] + a[0][2] * c[0],
            -a[3][0] * s[3] + a[3][1] * s[1] - a[3][2] * s[0], a[2][0] * s[3] - a[2][1] * s[1] + a[2][2] * s[0]]]
    return torch.stack([torch.stack(row, -1) for row in adj], -2) / det[..., None, None]


def pose_inverse(m: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) float64 inverse: ``torch.linalg.inv`` in eager; while exporting to ONNX (which has
    no matrix inverse) the closed-form cofactor expansion, equal to float64 rounding."""
    m = m.to(torch.float64)
    return _cofactor_inverse(m) if torch.onnx.is_in_onnx_export() else torch.linalg.inv(m)


def aug_ego2global(ego2global: torch.Tensor, bev_aug: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(..., 4, 4) ego->global and ego->augmented-ego -> augmented-ego -> global (float64)."""
    ego2global = ego2global.to(torch.float64)
    if bev_aug is None:
        return ego2global
    return ego2global @ torch.linalg.inv(bev_aug.to(torch.float64))


def relative_pose(prev_ego2global: torch.Tensor, cur_ego2global: torch.Tensor,
                  prev_bev_aug: Optional[torch.Tensor] = None,
                  cur_bev_aug: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(..., 4, 4) prev (augmented) ego frame -> current (augmented) ego frame, float64."""
    prev = aug_ego2global(prev_ego2global, prev_bev_aug)
    cur = aug_ego2global(cur_ego2global, cur_bev_aug)
    return torch.linalg.inv(cur) @ prev


def bev_cell_centers(bev_range: Sequence[float], shape: Tuple[int, int], device=None,
                     dtype=torch.float64) -> torch.Tensor:
    """(H, W, 2) ego (x, y) of each cell centre; torch twin of ``geometry.bev_grid_to_ego``."""
    x_min, y_min, x_max, y_max = (float(v) for v in bev_range)
    rows, cols = shape
    xs = x_min + (torch.arange(rows, device=device, dtype=dtype) + 0.5) * (x_max - x_min) / rows
    ys = y_min + (torch.arange(cols, device=device, dtype=dtype) + 0.5) * (y_max - y_min) / cols
    return torch.stack(torch.meshgrid(xs, ys, indexing='ij'), dim=-1)


def warp_bev(prev_bev: torch.Tensor, prev2cur: torch.Tensor, bev_range: Sequence[float],
             mode: str = 'bilinear', need_mask: bool = True) -> Tuple[torch.Tensor, Optional[torch.Tensor]]:
    """Resample prev_bev (B, C, H, W) on the current grid given prev2cur (B, 4, 4).

    Returns the aligned features (B, C, H, W) (zeros where the current cell was outside the
    previous raster) and that validity as a (B, 1, H, W) float mask (None without ``need_mask``).
    Only the planar part of the pose is used (BEV has no height axis).
    """
    if prev_bev.ndim != 4 or prev2cur.shape[-2:] != (4, 4) or prev2cur.shape[0] != prev_bev.shape[0]:
        raise ValueError(f'warp_bev: expected prev_bev (B, C, H, W) and prev2cur (B, 4, 4), got '
                         f'{tuple(prev_bev.shape)} and {tuple(prev2cur.shape)}')
    b, c, h, w = prev_bev.shape
    theta = grid_cur2prev(prev2cur, bev_range)  # (B, 2, 3) on grid_sample's [-1, 1] coordinates
    grid = F.affine_grid(theta, [b, 1, h, w], align_corners=False).to(prev_bev.dtype)  # (B, H, W, 2)
    # the channels in 4 groups sharing the grid: grid_sample parallelises over the batch only (and
    # smaller maps stay in cache); the result is the same
    groups = 4 if c % 4 == 0 and c >= 16 else 1
    aligned = F.grid_sample(prev_bev.reshape(b * groups, c // groups, h, w),
                            grid.repeat_interleave(groups, 0) if groups > 1 else grid,
                            mode=mode, padding_mode='zeros', align_corners=False).view(b, c, h, w)
    if not need_mask:
        return aligned, None
    inside = (grid.abs() <= 1.0).all(-1)[:, None].to(prev_bev.dtype)  # (B, 1, H, W)
    return aligned, inside


def normalised_cur2prev(prev2cur: torch.Tensor, bev_range: Sequence[float]) -> torch.Tensor:
    """(..., 4, 4) prev -> cur poses -> (..., 2, 3) affine maps of normalised raster positions
    (u = col / W along +y, v = row / H along +x, in [0, 1]) from the current frame into the previous one.

    The same motion as ``warp_bev`` applied to sampling locations instead of to a dense grid, so an
    attention can read an *unwarped* previous BEV at the moved locations (BEVFormer's trick).
    """
    x_min, y_min, x_max, y_max = (float(v) for v in bev_range)
    cur2prev = pose_inverse(prev2cur)
    planar = cur2prev[..., [0, 1, 3], :][..., [0, 1, 3]]  # (..., 3, 3): x, y, 1
    unit2ego = planar.new_tensor([[0.0, x_max - x_min, x_min], [y_max - y_min, 0.0, y_min], [0.0, 0.0, 1.0]])
    if torch.onnx.is_in_onnx_export():  # the constant inverse in closed form (ONNX has no inverse)
        ego2unit = planar.new_tensor([[0.0, 1.0 / (y_max - y_min), -y_min / (y_max - y_min)],
                                      [1.0 / (x_max - x_min), 0.0, -x_min / (x_max - x_min)], [0.0, 0.0, 1.0]])
    else:
        ego2unit = torch.linalg.inv(unit2ego)
    return (ego2unit @ planar @ unit2ego)[..., :2, :]


def grid_cur2prev(prev2cur: torch.Tensor, bev_range: Sequence[float]) -> torch.Tensor:
    """``normalised_cur2prev`` on ``grid_sample``'s [-1, 1] coordinates (g = 2 u - 1): (..., 2, 3),
    the ``theta`` of ``F.affine_grid``."""
    unit = normalised_cur2prev(prev2cur, bev_range)
    return torch.cat([unit[..., :2], (unit[..., :2].sum(-1) + 2 * unit[..., 2] - 1)[..., None]], -1)


def points_cur2prev(xy: torch.Tensor, prev2cur: torch.Tensor) -> torch.Tensor:
    """(A, k, 2) ego (x, y) in the current frame, poses (k, 4, 4) prev -> cur -> the same points in
    each previous frame s (A, k, 2): where the unwarped BEV of frame s holds them (planar part only)."""
    cur2prev = pose_inverse(prev2cur)  # (k, 4, 4)
    rot, trans = cur2prev[:, :2, :2], cur2prev[:, :2, 3]
    moved = torch.einsum('sij,asj->asi', rot, xy.to(torch.float64)) + trans[None]
    return moved.to(xy.dtype)
