"""Mix Transformer (MiT, SegFormer's encoder) B0-B5 with NVlabs/SegFormer's parameter names.

Names follow ``mmseg/models/backbones/mix_transformer.py`` of NVlabs/SegFormer
(``patch_embed{1-4}.proj/norm``, ``block{1-4}.{i}.norm1/attn.q/kv/proj/sr/norm/norm2/
mlp.fc1/dwconv.dwconv/fc2``, ``norm{1-4}``), so the official ``mit_b*.pth`` load through
``init_cfg=dict(type='Pretrained', checkpoint=PATH)``; the classifier ``head`` is not built.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from bevstack.models.utils.pretrained import apply_init_cfg
from bevstack.models.utils.stages import check_out_indices
from bevstack.registry import BACKBONES

# NVlabs/SegFormer constants: heads and sr ratios per stage, dims and depths per arch
NUM_HEADS = (1, 2, 5, 8)
SR_RATIOS = (8, 4, 2, 1)
MLP_RATIO = 4
ARCHS: Dict[str, Tuple[Tuple[int, ...], Tuple[int, ...]]] = {
    'b0': ((32, 64, 160, 256), (2, 2, 2, 2)),
    'b1': ((64, 128, 320, 512), (2, 2, 2, 2)),
    'b2': ((64, 128, 320, 512), (3, 4, 6, 3)),
    'b3': ((64, 128, 320, 512), (3, 4, 18, 3)),
    'b4': ((64, 128, 320, 512), (3, 8, 27, 3)),
    'b5': ((64, 128, 320, 512), (3, 6, 40, 3)),
}


class OverlapPatchEmbed(nn.Module):
    """Strided conv with overlapping windows (7x7/4 first, then 3x3/2) + LayerNorm -> tokens."""

    def __init__(self, c_in: int, dim: int, patch: int, stride: int):
        super().__init__()
        self.proj = nn.Conv2d(c_in, dim, patch, stride=stride, padding=patch // 2)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, int, int]:
        x = self.proj(x)
        h, w = x.shape[-2:]
        return self.norm(x.flatten(2).transpose(1, 2)), h, w


class EfficientSelfAttention(nn.Module):
    """Spatial-reduction attention: keys/values from a ``sr``-strided conv of the tokens."""

    def __init__(self, dim: int, heads: int, sr_ratio: int):
        super().__init__()
        self.heads, self.sr_ratio = heads, sr_ratio
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        if sr_ratio > 1:
            self.sr = nn.Conv2d(dim, dim, sr_ratio, stride=sr_ratio)
            self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        b, n, c = x.shape
        q = self.q(x).view(b, n, self.heads, c // self.heads).transpose(1, 2)
        src = x
        if self.sr_ratio > 1:
            src = self.sr(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)
            src = self.norm(src)
        k, v = self.kv(src).view(b, -1, 2, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class DWConv(nn.Module):
    """3x3 depthwise conv over the token grid (the "Mix" of Mix-FFN)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, padding=1, groups=dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        b, n, c = x.shape
        return self.dwconv(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)


class MixFFN(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1, self.dwconv, self.fc2 = nn.Linear(dim, hidden), DWConv(hidden), nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        return self.fc2(F.gelu(self.dwconv(self.fc1(x), h, w)))


def drop_path(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Stochastic depth: drop the residual branch per sample with probability ``p``."""
    if p == 0.0 or not training:
        return x
    keep = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(1 - p)
    return x * keep / (1 - p)


class MiTBlock(nn.Module):
    def __init__(self, dim: int, heads: int, sr_ratio: int, drop_path_p: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = EfficientSelfAttention(dim, heads, sr_ratio)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = MixFFN(dim, dim * MLP_RATIO)
        self.drop_path_p = drop_path_p

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        x = x + drop_path(self.attn(self.norm1(x), h, w), self.drop_path_p, self.training)
        return x + drop_path(self.mlp(self.norm2(x), h, w), self.drop_path_p, self.training)


@BACKBONES.register_module()
class MixVisionTransformer(nn.Module):
    """Images (B, 3, H, W) -> 4 feature maps at strides 4, 8, 16, 32 with the arch's dims."""

    def __init__(self, arch: str = 'b0', in_channels: int = 3, drop_path_rate: float = 0.1,
                 out_indices: Sequence[int] = (0, 1, 2, 3), init_cfg: Optional[dict] = None):
        super().__init__()
        if arch not in ARCHS:
            raise ValueError(f"MixVisionTransformer: arch must be one of {sorted(ARCHS)}, got {arch!r}")
        dims, depths = ARCHS[arch]
        self.arch, self.out_indices = arch, check_out_indices('MixVisionTransformer', out_indices)
        rates = np.linspace(0, drop_path_rate, sum(depths)).tolist()  # linear over all blocks
        c_in, start = in_channels, 0
        for s, (dim, depth) in enumerate(zip(dims, depths)):
            patch, stride = (7, 4) if s == 0 else (3, 2)
            self.add_module(f'patch_embed{s + 1}', OverlapPatchEmbed(c_in, dim, patch, stride))
            self.add_module(f'block{s + 1}', nn.ModuleList(
                MiTBlock(dim, NUM_HEADS[s], SR_RATIOS[s], rates[start + i]) for i in range(depth)))
            self.add_module(f'norm{s + 1}', nn.LayerNorm(dim, eps=1e-6))
            c_in, start = dim, start + depth
        self.out_channels: List[int] = [dims[i] for i in self.out_indices]
        self.init_cfg = init_cfg
        self.load_report: Optional[dict] = None
        self.init_weights()

    def init_weights(self) -> None:
        """Truncated-normal linears, fan-out convs (as NVlabs), then ``init_cfg`` Pretrained."""
        for mod in self.modules():
            if isinstance(mod, nn.Linear):
                nn.init.trunc_normal_(mod.weight, std=0.02)
                nn.init.zeros_(mod.bias)
            elif isinstance(mod, nn.Conv2d):
                fan_out = mod.kernel_size[0] * mod.kernel_size[1] * mod.out_channels // mod.groups
                nn.init.normal_(mod.weight, 0.0, (2.0 / fan_out) ** 0.5)
                nn.init.zeros_(mod.bias)
        self.load_report = apply_init_cfg(self, self.init_cfg, 'MixVisionTransformer')

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        b, outs = x.shape[0], []
        for s in range(max(self.out_indices) + 1):
            x, h, w = getattr(self, f'patch_embed{s + 1}')(x)
            for blk in getattr(self, f'block{s + 1}'):
                x = blk(x, h, w)
            x = getattr(self, f'norm{s + 1}')(x).transpose(1, 2).reshape(b, -1, h, w)
            if s in self.out_indices:
                outs.append(x)
        return tuple(outs)
