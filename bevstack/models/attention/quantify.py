"""Quantify attention (paper Eq. 1-2), read as a per-head channel self-correlation.

See docs/quantify_attention.md.  Per head h with d_h = C / H channels:
    Q_hat = Q / ||Q||_tokens                    (each channel L2-normalised over the tokens)
    Q'    = softmax(tau_h * Q_hat^T Q_hat)      (d_h x d_h: Eq. 1's sum over tokens of Q Q^T)
    out   = proj(K Q'^T)                        (N x d_h per head: Eq. 2's K * Q')
The enclosing layer adds the residual and norm, completing Eq. 2: norm(Q + K * Q').
The cost is linear in the number of tokens: no N x N matrix is ever formed.
"""
from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from bevstack.registry import ATTENTION
from .multihead import add_pos, resolve_key_value


@ATTENTION.register_module()
class QuantifyAttention(nn.Module):
    """Channel self-correlation attention, linear in tokens (XCiT-style cross-covariance).

    ``correlation='query'`` (Eq. 1-2, self-attention): the correlation comes from the queries
    and mixes the key tokens, row n of the output is key token n, so Nk must equal Nq.
    ``correlation='key'``: the correlation is built on the key side and mixes the query tokens,
    so the output keeps Nq rows for any Nk.  ``'auto'`` (default): 'query' when Nk == Nq, else
    'key'.  Returns (B, Nq, C) without the outer residual and norm.
    """

    def __init__(self, embed_dims: int = 256, num_heads: int = 8, dropout: float = 0.0,
                 bias: bool = True, init_temperature: float = 1.0, eps: float = 1e-6,
                 correlation: str = 'auto'):
        super().__init__()
        if embed_dims % num_heads:
            raise ValueError(f'embed_dims={embed_dims} must be divisible by num_heads={num_heads}')
        if correlation not in ('auto', 'query', 'key'):
            raise ValueError(f"QuantifyAttention: correlation must be 'auto', 'query' or 'key', "
                             f'got {correlation!r}')
        self.correlation = correlation
        self.embed_dims, self.num_heads, self.eps = embed_dims, num_heads, eps
        self.q_proj = nn.Linear(embed_dims, embed_dims, bias=bias)
        self.k_proj = nn.Linear(embed_dims, embed_dims, bias=bias)
        self.out_proj = nn.Linear(embed_dims, embed_dims, bias=bias)
        self.temperature = nn.Parameter(torch.full((num_heads, 1, 1), float(init_temperature)))
        self.attn_drop = nn.Dropout(dropout)
        self.proj_drop = nn.Dropout(dropout)

    def _split_heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.num_heads, -1).transpose(1, 2)  # (B, H, N, d_h)

    def self_correlation(self, x: torch.Tensor) -> torch.Tensor:
        """(B, H, N, d_h) tokens -> (B, H, d_h, d_h) softmax(tau * X_hat^T X_hat), Eq. (1)."""
        x_hat = F.normalize(x, dim=-2, eps=self.eps)  # unit L2 norm of each channel over tokens
        corr = x_hat.transpose(-2, -1) @ x_hat  # (B, H, d_h, d_h), cosine similarities
        return self.attn_drop((corr * self.temperature).softmax(dim=-1))

    def forward(self, query: torch.Tensor, key: Optional[torch.Tensor] = None,
                value: Optional[torch.Tensor] = None, query_pos: Optional[torch.Tensor] = None,
                key_pos: Optional[torch.Tensor] = None,
                attn_mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """query (B, Nq, C); key (B, Nk, C).  ``value`` may only be the key itself (Eq. 2 has no
        separate value: K carries the content); ``attn_mask`` is not defined for this form."""
        if attn_mask is not None:
            raise NotImplementedError('QuantifyAttention mixes channels, not token pairs, so a token '
                                      'attn_mask has no meaning; use MultiheadAttention for masks')
        if value is not None and value is not (query if key is None else key):
            raise ValueError('QuantifyAttention: Eq. (2) uses K as the content (K * Q\'); pass '
                             'value=None or value=key, got a separate value tensor')
        key, _, key_pos = resolve_key_value(query, key, None, query_pos, key_pos)
        q = self._split_heads(self.q_proj(add_pos(query, query_pos)))  # (B, H, Nq, d_h)
        k = self._split_heads(self.k_proj(add_pos(key, key_pos)))  # (B, H, Nk, d_h)
        side = self.correlation
        if side == 'auto':
            side = 'query' if k.shape[-2] == q.shape[-2] else 'key'
        if side == 'query':
            if k.shape[-2] != q.shape[-2]:
                raise ValueError(f"QuantifyAttention(correlation='query') mixes key token n into "
                                 f'output row n, so it needs Nk == Nq; got Nq={q.shape[-2]}, '
                                 f"Nk={k.shape[-2]} (use correlation='key' or 'auto')")
            corr = self.self_correlation(q)  # (B, H, d_h, d_h): the query's self-correlation
            out = k @ corr.transpose(-2, -1)  # (B, H, N, d_h): K * Q'^T
        else:
            corr = self.self_correlation(k)  # key-side correlation: output must keep Nq rows
            out = q @ corr.transpose(-2, -1)  # (B, H, Nq, d_h)
        out = out.transpose(1, 2).flatten(2)  # (B, Nq, C)
        return self.proj_drop(self.out_proj(out))


def attention_flops(kind: str, num_tokens: int, embed_dims: int, num_heads: int) -> int:
    """Analytic forward FLOPs (2 per multiply-add, as FlopCounterMode) of one self-attention.

    standard: 4 projections 8*N*d^2 + QK^T and AV 4*N^2*d;
    quantify: 3 projections 6*N*d^2 + correlation and K*Q'^T 4*N*d^2/H.
    """
    n, d, h = num_tokens, embed_dims, num_heads
    if kind == 'standard':
        return 8 * n * d * d + 4 * n * n * d
    if kind == 'quantify':
        return 6 * n * d * d + 4 * n * d * (d // h)
    raise ValueError(f"attention_flops: kind must be 'standard' or 'quantify', got {kind!r}")
