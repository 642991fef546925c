"""Dense BEV modules evaluated on a SparseBEV's active cells only, with the modules' own parameters
(so one set of weights runs densely or sparsely, and on every cell both agree).

- ``conv2d``: a Conv2d as a gather of each output cell's k x k input rows by index and one matmul
  (the im2col of a submanifold convolution, Graham et al. 2018; spconv's SubMConv2d in PointBeV).
  Stride 1 writes the input's active set (submanifold); stride > 1 writes the output cells whose
  window holds an active input (spconv's SparseConv2d rule, PointBeV's down-sampling levels).
- ``batch_norm``: the BatchNorm2d module itself over the active rows (statistics of the active
  cells only, as BatchNorm1d on spconv features in PointBeV).
- element-wise activations on the rows; ``upsample_bilinear`` = F.interpolate(bilinear,
  align_corners=False) read at the target's active cells; ``cat`` along channels.
- ``SparseBEV.fill='mean'``: the conv reads an inactive neighbour inside the map as the mean of its
  window's active inputs, and the upsampling renormalises the bilinear weights over active sources.
- ``run``: an nn.Sequential (or one module) of the above."""
from __future__ import annotations

from typing import Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from .sparse_bev import SparseBEV

ELEMENTWISE = (nn.ReLU, nn.ReLU6, nn.LeakyReLU, nn.GELU, nn.SiLU, nn.Sigmoid, nn.Tanh, nn.Identity, nn.Dropout)


def _pair(v) -> Tuple[int, int]:
    return (int(v), int(v)) if isinstance(v, int) else (int(v[0]), int(v[1]))


def strided_structure(x: SparseBEV, kernel, stride, padding, dilation) -> SparseBEV:
    """The active set after a strided conv: output cells whose window holds an active input."""
    key = ('down', kernel, stride, padding, dilation)
    hit = x.cache.get(key)
    if hit is None:
        pooled = F.max_pool2d(x.mask[:, None].float(), kernel, stride, padding, dilation)[:, 0] > 0
        hit = x.cache[key] = SparseBEV.structure(pooled, x.fill)
    return hit


def conv2d(x: SparseBEV, conv: nn.Conv2d) -> SparseBEV:
    """`conv` (its weight and bias) at the active output cells; inactive inputs read as zero."""
    if conv.groups != 1 or conv.padding_mode != 'zeros' or isinstance(conv.padding, str):
        raise NotImplementedError(f'sparse conv2d: groups={conv.groups}, padding_mode={conv.padding_mode!r}, '
                                  f'padding={conv.padding!r}: only groups=1, zero padding given as integers '
                                  'run sparsely; use the dense path for this module')
    k, s, p, d = (_pair(v) for v in (conv.kernel_size, conv.stride, conv.padding, conv.dilation))
    out = x if s == (1, 1) else strided_structure(x, k, s, p, d)
    if s == (1, 1) and (p[0] * 2 != d[0] * (k[0] - 1) or p[1] * 2 != d[1] * (k[1] - 1)):
        raise NotImplementedError(f'sparse conv2d: kernel {k}, padding {p}, dilation {d} changes the grid size; '
                                  'a submanifold conv keeps it (padding = dilation * (kernel - 1) / 2)')
    c_out, c_in = conv.out_channels, conv.in_channels
    if x.feats.shape[1] != c_in:
        raise ValueError(f'sparse conv2d: {x.feats.shape[1]} input channels, the conv expects {c_in}')
    if k == (1, 1) and out is x:
        return x.replace(F.linear(x.feats, conv.weight.view(c_out, c_in), conv.bias))
    table, missing = out.neighbours(x, k, s, p, d)  # (M_out, kh * kw)
    src = torch.cat([x.feats, x.feats.new_zeros(1, c_in)])  # the zero row of inactive neighbours
    cols = src.index_select(0, table.reshape(-1)).view(*table.shape, c_in)  # (M_out, kh * kw, C_in)
    if x.fill == 'mean':  # inactive neighbours inside the map read the mean of the window's active inputs
        n_active = (table < len(x.coords)).sum(1, keepdim=True).clamp_min(1).to(cols.dtype)
        mean = cols.sum(1) / n_active
        cols = cols + missing[..., None].to(cols.dtype) * mean[:, None]
    cols = cols.flatten(1)  # (M_out, kh * kw * C_in)
    weight = conv.weight.permute(0, 2, 3, 1).reshape(c_out, -1)  # (C_out, kh, kw, C_in): the cols' order
    return out.replace(F.linear(cols, weight, conv.bias))


def batch_norm(x: SparseBEV, bn: nn.BatchNorm2d) -> SparseBEV:
    """The module on the rows viewed as a (1, C, M, 1) map: its statistics, running buffers and
    momentum exactly as the dense call over the active cells."""
    return x.replace(bn(x.feats.t()[None, :, :, None])[0, :, :, 0].t())


def upsample_bilinear(x: SparseBEV, target: SparseBEV) -> SparseBEV:
    """F.interpolate(x.to_dense(), size=target's H, W, mode='bilinear', align_corners=False) at
    target's active cells (inactive source cells read as zero)."""
    key = ('up', tuple(x.index.shape[-2:]))
    hit = target.cache.get(key)
    if hit is None or hit[0] is not x.index:
        (_, h_in, w_in), (_, h_out, w_out) = x.index.shape, target.index.shape
        b, r, c = target.coords.unbind(1)
        r0, r1, lr = _linear_source(r, h_in, h_out)
        c0, c1, lc = _linear_source(c, w_in, w_out)
        rows = torch.stack([x.index[b, r0, c0], x.index[b, r0, c1], x.index[b, r1, c0], x.index[b, r1, c1]], 1)
        weights = torch.stack([(1 - lr) * (1 - lc), (1 - lr) * lc, lr * (1 - lc), lr * lc], 1)
        if x.fill == 'mean':  # the weights of the active sources, renormalised (all inactive: zero)
            weights = weights * (rows >= 0)
            weights = weights / weights.sum(1, keepdim=True).clamp_min(1e-12)
        rows = torch.where(rows >= 0, rows, torch.full_like(rows, len(x.coords)))
        hit = target.cache[key] = (x.index, rows, weights)
    rows, weights = hit[1], hit[2]
    src = torch.cat([x.feats, x.feats.new_zeros(1, x.feats.shape[1])])
    gathered = src.index_select(0, rows.reshape(-1)).view(*rows.shape, -1)  # (M, 4, C)
    return target.replace((gathered * weights.to(gathered)[..., None]).sum(1))


def _linear_source(pos: torch.Tensor, n_in: int, n_out: int):
    """torch's bilinear source index (align_corners=False, ATen area_pixel_compute_source_index):
    src = max((dst + 0.5) * n_in / n_out - 0.5, 0), its floor, the next index (clamped) and the weight."""
    scale = torch.tensor(n_in / n_out, dtype=torch.float32, device=pos.device)
    src = ((pos.float() + 0.5) * scale - 0.5).clamp(min=0)
    i0 = src.long().clamp(max=n_in - 1)
    i1 = torch.where(i0 < n_in - 1, i0 + 1, i0)
    return i0, i1, (src - i0.float()).clamp(0, 1)


def cat(parts) -> SparseBEV:
    """Channel concatenation of maps on one active set."""
    first = parts[0]
    if any(p.index is not first.index for p in parts[1:]):
        raise ValueError('sparse cat: the maps have different active sets')
    return first.replace(torch.cat([p.feats for p in parts], 1))


def run(module: nn.Module, x: SparseBEV) -> SparseBEV:
    """`module` (Conv2d, BatchNorm2d, an element-wise activation or an nn.Sequential of them) on x."""
    if isinstance(module, nn.Sequential):
        for m in module:
            x = run(m, x)
        return x
    if isinstance(module, nn.Conv2d):
        return conv2d(x, module)
    if isinstance(module, nn.BatchNorm2d):
        return batch_norm(x, module)
    if isinstance(module, ELEMENTWISE):
        return x.replace(module(x.feats))
    raise NotImplementedError(f'sparse BEV: no sparse rule for {type(module).__name__}; build the layer from Conv2d, '
                              'BatchNorm2d and element-wise activations, or run it densely (sparse_bev=False)')
