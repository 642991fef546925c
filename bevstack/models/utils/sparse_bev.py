"""SparseBEV: the active cells of a BEV map as a feature matrix, in pure torch (no spconv).

The submanifold sparse tensor of PointBeV's sparse UNet and heads (Chambon et al., CVPR 2024, which
runs spconv's SubMConv2d; submanifold convolutions: Graham et al., CVPR 2018): only the active cells
hold features, a convolution reads its active neighbours (inactive ones count as zero) and writes
the active cells only.  With every cell active it is the dense map.

``feats`` (M, C): one row per active cell, rows in (b, row, col) order; ``coords`` (M, 3) long
(b, row, col); ``index`` (B, H, W) long: the cell's row, -1 where inactive.  Maps derived at the same
active set (after a conv, a norm, an activation) share coords, index and the cache of neighbour
tables, so a table is built once per forward and kernel geometry.

``fill`` says what a convolution reads at an inactive neighbour inside the map: ``'zero'`` (the
submanifold rule of spconv / PointBeV) or ``'mean'`` (the mean of the window's active inputs, ours: a
sparse-trained conv then sees inputs on the scale of the dense inference's, where every neighbour is
active).  Outside the map both read zero, as the dense conv's padding; with every cell active the two agree."""
from __future__ import annotations

from typing import Optional, Tuple

import torch


class SparseBEV:
    """Active cells of a (B, C, H, W) map; build with ``from_dense`` / ``from_cells`` / ``structure``."""

    __slots__ = ('feats', 'coords', 'index', 'cache', 'fill')
    FILLS = ('zero', 'mean')

    def __init__(self, feats: Optional[torch.Tensor], coords: torch.Tensor, index: torch.Tensor,
                 cache: Optional[dict] = None, fill: str = 'zero'):
        if fill not in self.FILLS:
            raise ValueError(f'SparseBEV: fill={fill!r}; choose one of {self.FILLS}')
        self.feats, self.coords, self.index, self.fill = feats, coords, index, fill
        self.cache = {} if cache is None else cache

    # ----------------------------------------------------------------- construction
    @classmethod
    def structure(cls, mask: torch.Tensor, fill: str = 'zero') -> 'SparseBEV':
        """The active set of `mask` (B, H, W) bool, without features."""
        if mask.dim() != 3:
            raise ValueError(f'SparseBEV.structure: mask must be (B, H, W), got {tuple(mask.shape)}')
        coords = mask.nonzero()  # row-major: (b, row, col) order
        index = torch.full(mask.shape, -1, dtype=torch.long, device=mask.device)
        index.view(-1)[cls._flat(coords, mask.shape)] = torch.arange(len(coords), device=mask.device)
        return cls(None, coords, index, fill=fill)

    @classmethod
    def from_dense(cls, dense: torch.Tensor, mask: torch.Tensor, fill: str = 'zero') -> 'SparseBEV':
        """(B, C, H, W) features at the cells of `mask` (B, H, W) bool."""
        s = cls.structure(mask, fill)
        return s.replace(s.gather(dense))

    @classmethod
    def from_cells(cls, cells: torch.Tensor, values: torch.Tensor, hw: Tuple[int, int],
                   fill: str = 'zero') -> 'SparseBEV':
        """Flat cell indices `cells` (B, N) (row * W + col) with `values` (B, N, C) -> the map over
        the union of the cells.  A repeated cell takes its first occurrence's value (so its
        gradient flows once, not once per repeat)."""
        s = cls.structure(cell_mask(cells, hw), fill)
        rows = s.rows_of(cells).reshape(-1)  # (B * N,)
        pos = torch.arange(len(rows), device=rows.device)
        first = torch.full((len(s.coords),), len(rows), dtype=torch.long, device=rows.device)
        first = first.scatter_reduce(0, rows, pos, 'amin')  # every active cell is named at least once
        return s.replace(values.reshape(len(rows), -1).index_select(0, first))

    def replace(self, feats: torch.Tensor) -> 'SparseBEV':
        """The same active set with other features (M, C')."""
        if feats.shape[0] != len(self.coords):
            raise ValueError(f'SparseBEV.replace: {feats.shape[0]} rows for {len(self.coords)} active cells')
        return SparseBEV(feats, self.coords, self.index, self.cache, self.fill)

    # ----------------------------------------------------------------- views
    @property
    def shape(self) -> Tuple[int, int, int, int]:
        """(B, C, H, W) of the dense map this one stands for."""
        b, h, w = self.index.shape
        return b, (0 if self.feats is None else self.feats.shape[1]), h, w

    @property
    def device(self) -> torch.device:
        return self.index.device

    @property
    def mask(self) -> torch.Tensor:
        return self.index >= 0

    @staticmethod
    def _flat(coords: torch.Tensor, bhw) -> torch.Tensor:
        _, h, w = bhw
        return (coords[:, 0] * h + coords[:, 1]) * w + coords[:, 2]

    def flat(self) -> torch.Tensor:
        """(M,) flat positions b * H * W + row * W + col of the active cells."""
        return self._flat(self.coords, self.index.shape)

    def rows_of(self, cells: torch.Tensor) -> torch.Tensor:
        """Rows (B, N) of the flat cells `cells` (B, N); -1 where a cell is inactive."""
        return torch.gather(self.index.flatten(1), 1, cells)

    def gather(self, dense: torch.Tensor) -> torch.Tensor:
        """A dense (B, C, H, W) map -> (M, C) at the active cells; (B, H, W) -> (M,)."""
        b, h, w = self.index.shape
        if dense.dim() == 3:
            return dense.reshape(-1).index_select(0, self.flat())
        return dense.permute(0, 2, 3, 1).reshape(b * h * w, -1).index_select(0, self.flat())

    def to_dense(self) -> torch.Tensor:
        """(B, C, H, W), zero at the inactive cells."""
        b, c, h, w = self.shape
        out = self.feats.new_zeros(b * h * w, c).index_copy(0, self.flat(), self.feats)
        return out.view(b, h, w, c).permute(0, 3, 1, 2)

    def neighbours(self, src: 'SparseBEV', kernel, stride, padding, dilation) -> Tuple[torch.Tensor, torch.Tensor]:
        """(M, kh * kw) rows of `src` read by a convolution writing this map's active cells (as in
        torch's Conv2d: input = out * stride - padding + k * dilation); offsets in (kh, kw) row-major
        order; an inactive or outside cell reads row ``len(src.coords)`` (the zero row).  Also (M, kh * kw)
        bool: the offsets at an inactive cell inside the map (where ``fill='mean'`` reads the mean)."""
        key = ('conv', tuple(kernel), tuple(stride), tuple(padding), tuple(dilation))
        hit = self.cache.get(key)
        if hit is not None and hit[0] is src.index:
            return hit[1], hit[2]
        dev = self.coords.device
        ki = torch.arange(kernel[0], device=dev).repeat_interleave(kernel[1])
        kj = torch.arange(kernel[1], device=dev).repeat(kernel[0])
        b, r, c = self.coords[:, :1], self.coords[:, 1:2], self.coords[:, 2:]
        rr = r * stride[0] - padding[0] + ki[None] * dilation[0]
        cc = c * stride[1] - padding[1] + kj[None] * dilation[1]
        _, h, w = src.index.shape
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        rows = src.index[b.expand_as(rr), rr.clamp(0, h - 1), cc.clamp(0, w - 1)]
        missing = inside & (rows < 0)
        rows = torch.where(inside & (rows >= 0), rows, torch.full_like(rows, len(src.coords)))
        self.cache[key] = (src.index, rows, missing)
        return rows, missing


def cell_mask(cells: torch.Tensor, hw: Tuple[int, int]) -> torch.Tensor:
    """Flat cell indices (B, N) -> (B, H, W) bool of the cells named."""
    mask = torch.zeros(cells.shape[0], hw[0] * hw[1], dtype=torch.bool, device=cells.device)
    mask.scatter_(1, cells, True)
    return mask.view(cells.shape[0], *hw)
