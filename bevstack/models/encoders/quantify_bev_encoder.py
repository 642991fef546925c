"""Quantify Transformer BEV encoder: learned BEV queries read the cameras through spatial
cross-attention, with self-attention of a configurable type (Quantify or standard)."""
import copy
from typing import Sequence, Tuple

import numpy as np
import torch
from torch import nn

from bevstack.geometry import bev_grid_to_ego
from bevstack.models.utils import LearnedPositionalEncoding2D, SinePositionalEncoding2D
from bevstack.registry import ATTENTION, ENCODERS


def pillar_reference_points(pc_range: Sequence[float], bev_h: int, bev_w: int,
                            num_points_in_pillar: int) -> torch.Tensor:
    """(1, bev_h * bev_w, D, 3) ego xyz: each BEV cell centre at D evenly spaced heights.

    Query n = i * bev_w + j is raster cell [i, j]: row i along +x, col j along +y
    (``geometry.bev_grid_to_ego``); heights are the centres of D equal slices of [z_min, z_max].
    """
    x_min, y_min, z_min, x_max, y_max, z_max = pc_range
    xy = bev_grid_to_ego((x_min, y_min, x_max, y_max), (bev_h, bev_w)).reshape(-1, 2)  # (N, 2)
    z = z_min + (np.arange(num_points_in_pillar) + 0.5) * (z_max - z_min) / num_points_in_pillar
    pts = np.concatenate([np.repeat(xy[:, None], num_points_in_pillar, 1),
                          np.broadcast_to(z[None, :, None], (len(xy), num_points_in_pillar, 1))], -1)
    return torch.tensor(pts, dtype=torch.float32)[None]


def _channel_first(query: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(B, N, C) queries -> contiguous (B, C, h, w): the heads, the fusion and the streaming cache
    read it channel-first; 2-D transpose copies per sample use the fast CPU copy kernel, a batched
    3-D one does not."""
    if torch.jit.is_tracing():  # ONNX export: one batched transpose keeps the batch axis dynamic
        return query.transpose(1, 2).reshape(query.shape[0], -1, h, w)
    planes = [q.t().contiguous() for q in query]  # B x (C, N)
    out = planes[0][None] if len(planes) == 1 else torch.stack(planes)
    return out.view(len(planes), -1, h, w)


def _img_hw(img_shape) -> Tuple[int, int]:
    """(H, W), a tensor, or a per-sample list of equal (H, W) -> one (H, W)."""
    if torch.is_tensor(img_shape):
        img_shape = img_shape.tolist()
    if len(img_shape) and isinstance(img_shape[0], (list, tuple)):
        shapes = {tuple(int(v) for v in s[:2]) for s in img_shape}
        if len(shapes) != 1:
            raise ValueError(f'QuantifyBEVEncoder: samples of one batch need one img_shape, got '
                             f'{sorted(shapes)}')
        img_shape = shapes.pop()
    if len(img_shape) < 2:
        raise ValueError(f'QuantifyBEVEncoder: img_shape must be (H, W), got {img_shape!r}')
    return int(img_shape[0]), int(img_shape[1])


class BEVEncoderLayer(nn.Module):
    """self-attn -> norm(residual) -> spatial cross-attn -> norm(residual) -> FFN -> norm(residual)."""

    def __init__(self, embed_dims: int, self_attn: dict, cross_attn: dict, ffn_dims: int,
                 dropout: float = 0.1):
        super().__init__()
        self.self_attn = ATTENTION.build(self_attn)
        self.cross_attn = ATTENTION.build(cross_attn)
        self.ffn = nn.Sequential(nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True),
                                 nn.Dropout(dropout), nn.Linear(ffn_dims, embed_dims),
                                 nn.Dropout(dropout))
        self.norms = nn.ModuleList(nn.LayerNorm(embed_dims) for _ in range(3))
        self.drop = nn.Dropout(dropout)

    def forward(self, query, bev_pos, mlvl_feats, ref_points_3d, ego2img, img_shape, depth=None):
        """query (B, N_bev, C) -> (B, N_bev, C); ``depth`` (optional) weights the cross-attention."""
        query = self.norms[0](query + self.drop(self.self_attn(query, query_pos=bev_pos)))
        extra = {} if depth is None else dict(depth=depth)
        cross = self.cross_attn(query, mlvl_feats, ref_points_3d, ego2img, img_shape,
                                query_pos=bev_pos, **extra)
        query = self.norms[1](query + cross)
        return self.norms[2](query + self.ffn(query))


@ENCODERS.register_module()
class QuantifyBEVEncoder(nn.Module):
    """Multi-camera features -> BEV features (B, C, bev_h, bev_w) in the ego raster convention."""

    def __init__(self, embed_dims: int = 256, bev_h: int = 200, bev_w: int = 200,
                 pc_range: Sequence[float] = (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0),
                 num_layers: int = 6, num_points_in_pillar: int = 4,
                 self_attn: dict = dict(type='QuantifyAttention', num_heads=8),
                 cross_attn: dict = dict(type='SpatialCrossAttention', num_points=4, num_heads=8),
                 ffn_dims: int = 512, num_cams: int = 6, num_levels: int = 4,
                 positional_encoding: str = 'learned', dropout: float = 0.1):
        super().__init__()
        if len(pc_range) != 6:
            raise ValueError(f'QuantifyBEVEncoder: pc_range must be (x_min, y_min, z_min, x_max, '
                             f'y_max, z_max), got {pc_range!r}')
        self.embed_dims, self.bev_h, self.bev_w = embed_dims, bev_h, bev_w
        self.pc_range = tuple(float(v) for v in pc_range)
        self.num_cams, self.num_levels = num_cams, num_levels
        self.bev_queries = nn.Embedding(bev_h * bev_w, embed_dims)
        self.positional_encoding = self._build_pos(positional_encoding)
        self_cfg = self._with_defaults(self_attn, embed_dims=embed_dims)
        cross_cfg = self._with_defaults(cross_attn, embed_dims=embed_dims, num_cams=num_cams,
                                        num_levels=num_levels, num_z_anchors=num_points_in_pillar)
        self.layers = nn.ModuleList(
            BEVEncoderLayer(embed_dims, copy.deepcopy(self_cfg), copy.deepcopy(cross_cfg),
                            ffn_dims, dropout) for _ in range(num_layers))
        self.register_buffer('ref_points_3d', pillar_reference_points(
            self.pc_range, bev_h, bev_w, num_points_in_pillar), persistent=False)

    def _build_pos(self, kind: str) -> nn.Module:
        if self.embed_dims % 4:
            raise ValueError(f'QuantifyBEVEncoder: embed_dims={self.embed_dims} must be divisible '
                             f'by 4 for a 2D positional encoding')
        if kind == 'learned':
            return LearnedPositionalEncoding2D(self.embed_dims // 2, self.bev_h, self.bev_w)
        if kind == 'sine':
            return SinePositionalEncoding2D(self.embed_dims // 2)
        raise ValueError(f"QuantifyBEVEncoder: positional_encoding must be 'learned' or 'sine', "
                         f'got {kind!r}')

    @staticmethod
    def _with_defaults(cfg: dict, **defaults) -> dict:
        cfg = dict(cfg)
        for key, value in defaults.items():
            if key in cfg and cfg[key] != value:
                raise ValueError(f"QuantifyBEVEncoder: attention config {cfg.get('type')!r} sets "
                                 f'{key}={cfg[key]!r} but the encoder uses {key}={value!r}')
            cfg[key] = value
        return cfg

    def bev_pos(self) -> torch.Tensor:
        """(1, C, bev_h, bev_w) positional embedding of the BEV raster (also usable by heads)."""
        return self.positional_encoding(self.bev_h, self.bev_w).to(self.bev_queries.weight)

    def forward(self, mlvl_feats: Sequence[torch.Tensor], ego2img: torch.Tensor,
                img_shape, depth: dict = None) -> torch.Tensor:
        """mlvl_feats: per level (B, N_cam, C, H_l, W_l); ego2img (B, N_cam, 4, 4) for the
        network input image of size img_shape (H, W) -> BEV features (B, C, bev_h, bev_w).
        ``depth = dict(probs=(B, N_cam, D, Hf, Wf), range=(min, max))`` (a DepthNet's output)
        weights every reference point by its depth's probability (models/depth)."""
        batch = mlvl_feats[0].shape[0]
        hw = _img_hw(img_shape)
        query = self.bev_queries.weight[None].expand(batch, -1, -1)  # (B, N_bev, C)
        bev_pos = self.bev_pos().flatten(2).transpose(1, 2).expand(batch, -1, -1)  # (B, N_bev, C)
        ref = self.ref_points_3d.to(query.dtype)  # (1, N_bev, D, 3)
        for layer in self.layers:
            query = layer(query, bev_pos, mlvl_feats, ref, ego2img, hw, depth)
        return _channel_first(query, self.bev_h, self.bev_w)
