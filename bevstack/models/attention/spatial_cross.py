"""Spatial cross-attention (paper Eq. 3, as in BEVFormer): BEV queries read the camera features
around the projections of their pillar's 3D reference points, averaged over the cameras hit."""
import contextlib
import math
from typing import Sequence, Tuple

import torch
from torch import nn

from bevstack.registry import ATTENTION
from .deformable import ms_deform_sample
from .multihead import add_pos
from ..depth.depth_weight import depth_weights


def project_reference_points(ref_points: torch.Tensor, ego2img: torch.Tensor,
                             img_shape: Tuple[int, int], eps: float = 1e-5, return_depth: bool = False):
    """Project ego-frame points into every camera.

    ref_points (B, Nq, D, 3) ego xyz; ego2img (B, N_cam, 4, 4) -> (u d, v d, d, 1).
    Returns float32 normalised image locations (B, N_cam, Nq, D, 2) as (u / W, v / H) and
    ``valid`` (B, N_cam, Nq, D): in front of the camera (d > eps) and inside the image;
    with ``return_depth`` also the camera depth d (B, N_cam, Nq, D).
    """
    height, width = float(img_shape[0]), float(img_shape[1])
    ref_points = ref_points.float()  # u*d reaches ~1e5: never project in half precision
    hom = torch.cat([ref_points, torch.ones_like(ref_points[..., :1])], dim=-1)  # (B, Nq, D, 4)
    no_autocast = (torch.autocast(device_type=hom.device.type, enabled=False)
                   if hom.device.type in ('cpu', 'cuda') else contextlib.nullcontext())
    with no_autocast:
        cam = torch.einsum('bcij,bqdj->bcqdi', ego2img.float(), hom)  # (B, N_cam, Nq, D, 4)
    depth = cam[..., 2]
    uv = cam[..., :2] / depth.clamp(min=eps)[..., None]
    locs = uv / uv.new_tensor([width, height])
    valid = ((depth > eps) & (locs[..., 0] > 0) & (locs[..., 0] < 1)
             & (locs[..., 1] > 0) & (locs[..., 1] < 1))
    return (locs, valid, depth) if return_depth else (locs, valid)


@ATTENTION.register_module()
class SpatialCrossAttention(nn.Module):
    """Multi-camera, multi-scale deformable cross-attention from BEV queries to image features.

    Each query has ``num_z_anchors`` 3D reference points (its pillar); each is projected into
    every camera, and ``num_points`` learned offsets per (head, level, anchor) sample around it
    with learned softmax weights.  Offsets and weights come from the query alone, so one set is
    shared by all cameras; anchors outside a camera get weight 0 there, and the result is the
    mean over the cameras hit (Eq. 3).  Returns (B, Nq, C) after the output projection.
    ``gather_hits`` samples, per camera, only the queries that hit it (same result, less work).
    ``set_static_hits`` (the ONNX export, deploy/static_hits.py) fixes, per camera, the queries that
    may hit it: those are gathered by constant indices (static shapes) and ``hit_overflow`` (B,) counts
    the hits outside them (0 when the result equals the other forms).
    """

    def __init__(self, embed_dims: int = 256, num_cams: int = 6, num_levels: int = 4,
                 num_points: int = 4, num_heads: int = 8, num_z_anchors: int = 4,
                 dropout: float = 0.1, eps: float = 1e-5, gather_hits: bool = True):
        super().__init__()
        if embed_dims % num_heads:
            raise ValueError(f'embed_dims={embed_dims} must be divisible by num_heads={num_heads}')
        self.embed_dims, self.num_cams, self.num_levels = embed_dims, num_cams, num_levels
        self.num_points, self.num_heads, self.num_z_anchors = num_points, num_heads, num_z_anchors
        self.eps, self.gather_hits = eps, gather_hits
        self.static_hits = None  # per camera (K_c,) int64 query indices; set_static_hits
        self.static_mask = None  # (N_cam, Nq) bool: the same sets as a mask
        self.hit_overflow = None  # (B,) int64 after a forward with static hits
        n_samples = num_heads * num_levels * num_z_anchors * num_points
        self.sampling_offsets = nn.Linear(embed_dims, n_samples * 2)
        self.attention_weights = nn.Linear(embed_dims, n_samples)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.dropout = nn.Dropout(dropout)
        self.init_weights()

    def init_weights(self) -> None:
        """Offsets start on a ring of radius 1..P pixels, one direction per head (Deformable DETR)."""
        nn.init.zeros_(self.sampling_offsets.weight)
        angles = torch.arange(self.num_heads, dtype=torch.float32) * (2 * math.pi / self.num_heads)
        ring = torch.stack([angles.cos(), angles.sin()], -1)  # (M, 2)
        ring = ring / ring.abs().max(-1, keepdim=True).values
        radii = torch.arange(1, self.num_points + 1, dtype=torch.float32)  # (P,)
        bias = ring[:, None, None, None, :] * radii[None, None, None, :, None]  # (M, 1, 1, P, 2)
        bias = bias.expand(-1, self.num_levels, self.num_z_anchors, -1, -1)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(bias.reshape(-1))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def _check_inputs(self, query, mlvl_feats, ref_points_3d, ego2img) -> None:
        if len(mlvl_feats) != self.num_levels:
            raise ValueError(f'SpatialCrossAttention: built for {self.num_levels} levels, got '
                             f'{len(mlvl_feats)} feature maps')
        n_cam = mlvl_feats[0].shape[1]
        if ego2img.shape[1] != n_cam or n_cam != self.num_cams:
            raise ValueError(f'SpatialCrossAttention: num_cams={self.num_cams}, features have '
                             f'{n_cam} cameras, ego2img {tuple(ego2img.shape)}')
        if ref_points_3d.shape[-2] != self.num_z_anchors:
            raise ValueError(f'SpatialCrossAttention: built for {self.num_z_anchors} reference '
                             f'points per query, got ref_points_3d {tuple(ref_points_3d.shape)}')

    def _camera_values(self, mlvl_feats: Sequence[torch.Tensor]):
        """Per level (B, N_cam, C, H, W) -> value maps (B, N_cam, M, d_h, H, W)."""
        values = []
        for feat in mlvl_feats:
            b, n_cam, c, h, w = feat.shape
            v = self.value_proj(feat.permute(0, 1, 3, 4, 2))  # (B, N_cam, H, W, C)
            values.append(v.view(b, n_cam, h, w, self.num_heads, -1).permute(0, 1, 4, 5, 2, 3))
        return values

    @staticmethod
    def _sample(cam_values, ref_locs, cam_weight, offsets, weights) -> torch.Tensor:
        """ref_locs (B, Q, D, 2), cam_weight (B, Q, D) (0 where the camera does not see the anchor),
        offsets (B, Q, M, L, D, P, 2), weights (B, Q, M, L, D, P) -> (B, Q, C)."""
        locs = ref_locs[:, :, None, None, :, None, :] + offsets  # (B, Q, M, L, D, P, 2)
        w = weights * cam_weight[:, :, None, None, :, None].to(weights.dtype)
        return ms_deform_sample(cam_values, locs.flatten(4, 5), w.flatten(4, 5))

    def _read_camera(self, cam_values, ref_locs, cam_valid, cam_weight, offsets, weights) -> torch.Tensor:
        """One camera's reads for every query (B, Nq, C): zero for queries it does not see.

        Only the queries that hit the camera are sampled: they are gathered (hits first, padded
        to the batch's largest count), sampled, and scattered back.  On the meta device (FLOP
        counting, no data) or with ``gather_hits=False``, every query is sampled and masked.
        """
        hit = cam_valid.any(-1)  # (B, Nq)
        if hit.device.type == 'meta' or not self.gather_hits:
            return self._sample(cam_values, ref_locs, cam_weight, offsets, weights)
        b, n_q = hit.shape
        counts = hit.sum(1)  # (B,)
        max_hits = int(counts.max())
        if max_hits == 0:
            return cam_values[0].new_zeros(b, n_q, self.embed_dims)
        order = torch.argsort((~hit).to(torch.int8), dim=1, stable=True)[:, :max_hits]  # (B, K)
        keep = torch.arange(max_hits, device=hit.device)[None] < counts[:, None]  # (B, K) padding

        def take(x: torch.Tensor) -> torch.Tensor:  # (B, Nq, ...) -> (B, K, ...)
            idx = order.view(b, max_hits, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
            return torch.gather(x, 1, idx)

        sel_weight = take(cam_weight) * keep[..., None].to(cam_weight.dtype)  # padded rows read nothing
        sampled = self._sample(cam_values, take(ref_locs), sel_weight, take(offsets),
                               take(weights))  # (B, K, C)
        index = order[..., None].expand(-1, -1, self.embed_dims)
        out = sampled.new_zeros(b, n_q, self.embed_dims)
        return out.scatter_add(1, index, sampled * keep[..., None].to(sampled.dtype))

    def set_static_hits(self, mask) -> None:
        """mask (N_cam, Nq) bool: the queries each camera may see (a superset of every input's hits);
        None goes back to the data-dependent forms."""
        if mask is None:
            self.static_hits = self.static_mask = self.hit_overflow = None
            return
        if mask.dim() != 2 or mask.shape[0] != self.num_cams or mask.dtype != torch.bool:
            raise ValueError(f'SpatialCrossAttention.set_static_hits: need a ({self.num_cams}, Nq) bool mask, '
                             f'got {tuple(mask.shape)} {mask.dtype}')
        self.static_mask = mask.clone()
        self.static_hits = [m.nonzero().flatten() for m in mask]  # ascending query order, as gather_hits

    def _read_static(self, values, ref_locs, valid, cam_weight, offsets, weights) -> torch.Tensor:
        """Every camera's reads of its fixed query set, scattered to (B, Nq, C) (summed over cameras);
        ``hit_overflow`` (B,): hits outside the sets (their reads are missing: the caller must refuse)."""
        b, _, n_q, _ = valid.shape
        if n_q != self.static_mask.shape[1]:
            raise ValueError(f'SpatialCrossAttention: static hit sets for {self.static_mask.shape[1]} queries, '
                             f'got {n_q}: bake them again for this BEV grid (deploy.bake_hit_sets)')
        self.hit_overflow = (valid.any(-1) & ~self.static_mask).flatten(1).sum(1)
        parts = []
        for cam, idx in enumerate(self.static_hits):  # a loop over cameras; queries are vectorised
            take = lambda x: x.index_select(1, idx)  # noqa: E731  (B, Nq, ...) -> (B, K_c, ...)
            parts.append(self._sample([v[:, cam] for v in values], take(ref_locs[:, cam]),
                                      take(cam_weight[:, cam]), take(offsets), take(weights)))
        index = torch.cat(self.static_hits).view(1, -1, 1).expand(b, -1, self.embed_dims)
        total = parts[0].new_zeros(b, n_q, self.embed_dims)
        return total.scatter_add(1, index, torch.cat(parts, 1))

    def forward(self, query: torch.Tensor, mlvl_feats: Sequence[torch.Tensor],
                ref_points_3d: torch.Tensor, ego2img: torch.Tensor, img_shape,
                query_pos: torch.Tensor = None, depth: dict = None) -> torch.Tensor:
        """query (B, Nq, C); mlvl_feats per level (B, N_cam, C, H_l, W_l); ref_points_3d
        (B or 1, Nq, D, 3) ego xyz; ego2img (B, N_cam, 4, 4); img_shape (H, W) of the input;
        ``depth = dict(probs, range)`` weights each anchor by its depth's probability there."""
        self._check_inputs(query, mlvl_feats, ref_points_3d, ego2img)
        b, n_q, _ = query.shape
        m, n_lvl, n_z, n_p = self.num_heads, self.num_levels, self.num_z_anchors, self.num_points
        ref = ref_points_3d.expand(b, -1, -1, -1)
        ref_locs, valid, cam_depth = project_reference_points(ref, ego2img, img_shape, self.eps, return_depth=True)
        cam_weight = valid.to(query.dtype)  # (B, N_cam, Nq, D)
        if depth is not None:
            cam_weight = cam_weight * depth_weights(depth['probs'], ref_locs, cam_depth, depth['range'])
        q_in = add_pos(query, query_pos)
        level_hw = query.new_tensor([[f.shape[-1], f.shape[-2]] for f in mlvl_feats])  # (L, 2) W, H
        offsets = self.sampling_offsets(q_in).view(b, n_q, m, n_lvl, n_z, n_p, 2)
        offsets = offsets / level_hw[None, None, None, :, None, None, :]
        weights = self.attention_weights(q_in).view(b, n_q, m, n_lvl * n_z * n_p).softmax(-1)
        weights = weights.view(b, n_q, m, n_lvl, n_z, n_p)
        values = self._camera_values(mlvl_feats)
        if self.static_hits is not None:
            total = self._read_static(values, ref_locs, valid, cam_weight, offsets, weights)
        else:
            total = query.new_zeros(b, n_q, self.embed_dims)
            for cam in range(ego2img.shape[1]):  # a loop over cameras; queries/points are vectorised
                cam_values = [v[:, cam] for v in values]  # per level (B, M, d_h, H_l, W_l)
                total = total + self._read_camera(cam_values, ref_locs[:, cam], valid[:, cam],
                                                  cam_weight[:, cam], offsets, weights)
        hits = valid.any(-1).sum(1).clamp(min=1).to(total.dtype)  # (B, Nq) cameras hit
        return self.dropout(self.output_proj(total / hits[..., None]))
