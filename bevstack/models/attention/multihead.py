"""Standard multi-head scaled dot-product attention: the Table IV ablation baseline."""
from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from bevstack.registry import ATTENTION
from bevstack.models.utils import flop_formulas  # noqa: F401  (count CPU SDPA FLOPs)


def resolve_key_value(query, key, value, query_pos, key_pos):
    """Shared defaults of every attention here: key = query, value = key, key_pos = query_pos."""
    if key is None:
        key = query
        if key_pos is None:
            key_pos = query_pos
    if value is None:
        value = key
    return key, value, key_pos


def add_pos(x: torch.Tensor, pos: Optional[torch.Tensor]) -> torch.Tensor:
    return x if pos is None else x + pos


@ATTENTION.register_module()
class MultiheadAttention(nn.Module):
    """softmax(QK^T / sqrt(d_h)) V over all token pairs, via ``F.scaled_dot_product_attention``.

    Returns the attended output (B, Nq, C) without the outer residual and norm.
    """

    def __init__(self, embed_dims: int = 256, num_heads: int = 8, dropout: float = 0.0,
                 bias: bool = True):
        super().__init__()
        if embed_dims % num_heads:
            raise ValueError(f'embed_dims={embed_dims} must be divisible by num_heads={num_heads}')
        self.embed_dims, self.num_heads = embed_dims, num_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(embed_dims, embed_dims, bias=bias)
        self.k_proj = nn.Linear(embed_dims, embed_dims, bias=bias)
        self.v_proj = nn.Linear(embed_dims, embed_dims, bias=bias)
        self.out_proj = nn.Linear(embed_dims, embed_dims, bias=bias)
        self.proj_drop = nn.Dropout(dropout)

    def _split_heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.num_heads, -1).transpose(1, 2)  # (B, H, N, d_h)

    def forward(self, query: torch.Tensor, key: Optional[torch.Tensor] = None,
                value: Optional[torch.Tensor] = None, query_pos: Optional[torch.Tensor] = None,
                key_pos: Optional[torch.Tensor] = None,
                attn_mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """query (B, Nq, C); key / value (B, Nk, C); attn_mask broadcastable to (B, H, Nq, Nk)
        (bool: True = attend, or additive float)."""
        key, value, key_pos = resolve_key_value(query, key, value, query_pos, key_pos)
        q = self._split_heads(self.q_proj(add_pos(query, query_pos)))  # (B, H, Nq, d_h)
        k = self._split_heads(self.k_proj(add_pos(key, key_pos)))  # (B, H, Nk, d_h)
        v = self._split_heads(self.v_proj(value))  # (B, H, Nk, d_h)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask,
                                             dropout_p=self.dropout if self.training else 0.0)
        out = out.transpose(1, 2).flatten(2)  # (B, Nq, C)
        return self.proj_drop(self.out_proj(out))
