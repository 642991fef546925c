"""Swin Transformer parts on (B, H, W, C) maps (after microsoft/Swin-Transformer models/swin_transformer.py):
window attention with a relative position bias table of (2M - 1)^2 x heads, shifted windows by a
cyclic shift plus an attention mask, pad-to-window then crop, patch merging and drop path."""
from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn

MASK_VALUE = -100.0  # added to masked logits (the Swin value: exp(-100) is 0 in float32 softmax sums)


def relative_position_index(window: int) -> torch.Tensor:
    """(M^2, M^2) indices into the (2M - 1)^2 bias table: (dy + M - 1) * (2M - 1) + (dx + M - 1)."""
    coords = torch.stack(torch.meshgrid(torch.arange(window), torch.arange(window), indexing='ij')).flatten(1)
    rel = (coords[:, :, None] - coords[:, None, :]) + (window - 1)
    return rel[0] * (2 * window - 1) + rel[1]


def window_partition(x: torch.Tensor, window: int) -> torch.Tensor:
    """(B, H, W, C) with H, W multiples of M -> (B * nW, M * M, C)."""
    b, h, w, c = x.shape
    x = x.view(b, h // window, window, w // window, window, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, window * window, c)


def window_reverse(windows: torch.Tensor, window: int, h: int, w: int) -> torch.Tensor:
    """(B * nW, M * M, C) -> (B, H, W, C)."""
    c = windows.shape[-1]
    x = windows.view(-1, h // window, w // window, window, window, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, h, w, c)


@functools.lru_cache(maxsize=32)
def shift_attention_mask(h: int, w: int, window: int, shift: int, device=None,
                         dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(nW, M^2, M^2) additive mask of the cyclically shifted windows of a padded (h, w) map: cells
    that came from different regions of the unshifted map do not attend to each other. Built once per
    size, device and dtype (every forward asks for it; callers only read it)."""
    label = torch.zeros(h, w, device=device)
    cuts = (slice(0, -window), slice(-window, -shift), slice(-shift, None))
    n = 0
    for hs in cuts:
        for ws in cuts:
            label[hs, ws] = n
            n += 1
    win = window_partition(label[None, :, :, None], window).squeeze(-1)  # (nW, M^2)
    differ = win[:, None, :] != win[:, :, None]
    return torch.zeros_like(differ, dtype=dtype).masked_fill(differ, MASK_VALUE)


class WindowAttention(nn.Module):
    """Multi-head self-attention inside M x M windows with a learned relative position bias."""

    def __init__(self, dim: int, window: int, heads: int):
        super().__init__()
        self.window, self.heads, self.scale = window, heads, (dim // heads) ** -0.5
        self.bias_table = nn.Parameter(torch.zeros((2 * window - 1) ** 2, heads))
        nn.init.trunc_normal_(self.bias_table, std=0.02)
        self.register_buffer('bias_index', relative_position_index(window), persistent=False)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def position_bias(self) -> torch.Tensor:
        """(heads, M^2, M^2)."""
        n = self.window * self.window
        return self.bias_table[self.bias_index.reshape(-1)].view(n, n, -1).permute(2, 0, 1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """x (B * nW, N, C); mask (nW, N, N) additive or None."""
        bw, n, c = x.shape
        q, k, v = self.qkv(x).view(bw, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        attn = (q * self.scale) @ k.transpose(-2, -1) + self.position_bias()[None]
        if mask is not None:
            nw = mask.shape[0]
            attn = attn.view(bw // nw, nw, self.heads, n, n) + mask[None, :, None]
            attn = attn.view(bw, self.heads, n, n)
        out = attn.softmax(-1) @ v
        return self.proj(out.transpose(1, 2).reshape(bw, n, c))


class DropPath(nn.Module):
    """Stochastic depth: drop the residual branch per sample with probability p while training."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = x.new_empty((x.shape[0],) + (1,) * (x.dim() - 1)).bernoulli_(1 - self.p)
        return x * keep / (1 - self.p)


class SwinBlock(nn.Module):
    """LN -> (S)W-MSA -> residual, LN -> MLP -> residual on (B, H, W, C); pads to the window, crops back."""

    def __init__(self, dim: int, heads: int, window: int = 8, shift: int = 0, mlp_ratio: float = 4.0,
                 drop_path: float = 0.0):
        super().__init__()
        self.window, self.shift = window, shift
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = WindowAttention(dim, window, heads)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))
        self.drop_path = DropPath(drop_path)

    def window_attention(self, x: torch.Tensor) -> torch.Tensor:
        """(B, Hp, Wp, C) padded map -> (S)W-MSA output of the same shape (cyclic shift + mask)."""
        _, hp, wp, _ = x.shape
        shift = self.shift if min(hp, wp) > self.window else 0
        if shift:
            x = torch.roll(x, (-shift, -shift), (1, 2))
        mask = shift_attention_mask(hp, wp, self.window, shift, x.device, x.dtype) if shift else None
        out = window_reverse(self.attn(window_partition(x, self.window), mask), self.window, hp, wp)
        return torch.roll(out, (shift, shift), (1, 2)) if shift else out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, h, w, _ = x.shape
        m = self.window
        y = self.norm1(x)
        if h % m or w % m:
            y = F.pad(y, (0, 0, 0, (-w) % m, 0, (-h) % m))
        y = self.window_attention(y)[:, :h, :w]
        x = x + self.drop_path(y)
        return x + self.drop_path(self.mlp(self.norm2(x)))


class PatchMerging(nn.Module):
    """2 x 2 neighbours concatenated -> LN(4C) -> Linear 4C -> 2C (no bias); odd sizes padded."""

    def __init__(self, dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(4 * dim)
        self.reduction = nn.Linear(4 * dim, 2 * dim, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, h, w, _ = x.shape
        x = F.pad(x, (0, 0, 0, w % 2, 0, h % 2))
        x = torch.cat([x[:, 0::2, 0::2], x[:, 1::2, 0::2], x[:, 0::2, 1::2], x[:, 1::2, 1::2]], -1)
        return self.reduction(self.norm(x))
