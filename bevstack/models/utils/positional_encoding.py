"""2D positional encodings for raster queries (BEV grid): learned row/col tables or fixed sines.

Both return ``(1, 2 * num_feats, H, W)``: the first ``num_feats`` channels encode the row
(the BEV x axis), the rest the column (the BEV y axis).
"""
import math

import torch
from torch import nn


class LearnedPositionalEncoding2D(nn.Module):
    """Learned per-row and per-column embeddings, concatenated (as in DETR / BEVFormer)."""

    def __init__(self, num_feats: int, row_num_embed: int, col_num_embed: int):
        super().__init__()
        self.num_feats = num_feats
        self.row_embed = nn.Embedding(row_num_embed, num_feats)
        self.col_embed = nn.Embedding(col_num_embed, num_feats)
        nn.init.uniform_(self.row_embed.weight)
        nn.init.uniform_(self.col_embed.weight)

    def forward(self, height: int, width: int) -> torch.Tensor:
        if height > self.row_embed.num_embeddings or width > self.col_embed.num_embeddings:
            raise ValueError(f'LearnedPositionalEncoding2D holds {self.row_embed.num_embeddings} x '
                             f'{self.col_embed.num_embeddings} positions, asked for {height} x {width}')
        rows = self.row_embed.weight[:height]  # (H, F)
        cols = self.col_embed.weight[:width]  # (W, F)
        pos = torch.cat([rows[:, None, :].expand(height, width, -1),
                         cols[None, :, :].expand(height, width, -1)], dim=-1)  # (H, W, 2F)
        return pos.permute(2, 0, 1)[None]  # (1, 2F, H, W)


class SinePositionalEncoding2D(nn.Module):
    """Fixed sine/cosine encoding of normalised row/col positions (DETR's, normalised to 2*pi).

    The map of the last (H, W, device) asked for is kept and returned again (a 512 x 512 x 256 map costs
    ~120 ms to build on 2 CPU cores, every forward): callers read it and must not write into it."""

    def __init__(self, num_feats: int, temperature: float = 10000.0, scale: float = 2 * math.pi):
        super().__init__()
        if num_feats % 2:
            raise ValueError(f'SinePositionalEncoding2D needs an even num_feats, got {num_feats}')
        self.num_feats = num_feats
        self.temperature = temperature
        self.scale = scale
        self._cache = None  # ((height, width, device), map)

    def _encode(self, coords: torch.Tensor) -> torch.Tensor:
        """(n,) positions in [0, scale] -> (n, num_feats) interleaved sin/cos."""
        idx = torch.arange(self.num_feats, dtype=torch.float32, device=coords.device)
        dim_t = self.temperature ** (2 * torch.div(idx, 2, rounding_mode='floor') / self.num_feats)
        angles = coords[:, None] / dim_t  # (n, F)
        return torch.stack([angles[:, 0::2].sin(), angles[:, 1::2].cos()], dim=-1).flatten(1)

    def forward(self, height: int, width: int, device=None) -> torch.Tensor:
        key = (int(height), int(width), torch.device(device) if device is not None else torch.device('cpu'))
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, self._build(height, width, key[2]))
        return self._cache[1]

    def _build(self, height: int, width: int, device) -> torch.Tensor:
        rows = (torch.arange(height, dtype=torch.float32, device=device) + 0.5) / height * self.scale
        cols = (torch.arange(width, dtype=torch.float32, device=device) + 0.5) / width * self.scale
        row_enc, col_enc = self._encode(rows), self._encode(cols)  # (H, F), (W, F)
        pos = torch.cat([row_enc[:, None, :].expand(height, width, -1),
                         col_enc[None, :, :].expand(height, width, -1)], dim=-1)  # (H, W, 2F)
        return pos.permute(2, 0, 1)[None]  # (1, 2F, H, W)
