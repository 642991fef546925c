"""AxisFusionPCCN: one LiDAR scan -> a (B, C, H, W) BEV feature map (the IndoorBEV point encoder).

Our reading of the seed (docs/indoorbev.md): points are grouped into 3D clusters (BEV cell x z-bin);
each point is described by its offsets to the cluster mean, its z and intensity; an X-Z branch sees
(dx, dz, z, i) and a Y-Z branch (dy, dz, z, i), each an MLP followed by a max over the cluster; the two
are fused linearly to C, a z-bin embedding is added, a max over the column's z-bins gives the cell
feature, LayerNorm normalises it and it is scattered to the raster (empty cells stay zero).
Raster convention of the project: row i along +x from x_min, column j along +y from y_min; a point
goes to cell floor((x - x_min) / dx) (a point on x_max is out of range).
``forward_padded`` is the same encoder on a fixed-capacity (B, N_max, 4) tensor plus a point count, in
static shapes (no ``unique``): the ONNX export's form (docs/deployment.md, IndoorBEV).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from bevstack.models.utils.scatter_reduce import scatter_reduce_rows
from bevstack.registry import ENCODERS


def _mlp(c_in: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(c_in, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True),
                         nn.Linear(hidden, hidden))


def _scatter(values: torch.Tensor, index: torch.Tensor, size: int, reduce: str) -> torch.Tensor:
    """(N, C) values reduced into (size, C) rows by index (N,) ('amax' or 'mean'; empty rows 0)."""
    out = values.new_zeros(size, values.shape[1])
    return out.scatter_reduce(0, index[:, None].expand_as(values), values, reduce=reduce, include_self=False)


def cell_index(xyz: torch.Tensor, pc_range: Sequence[float], voxel_size: Sequence[float], z_bins: int,
               grid: Sequence[int]):
    """(N, 3) -> per point (row, col, z-bin) int64 and the in-range mask (floor rule, max edges excluded);
    the encoder's cell rule, also used by the deploy predictor to drop what the encoder drops."""
    x0, y0, z0, x1, y1, z1 = pc_range
    dz = (z1 - z0) / z_bins
    row = torch.floor((xyz[:, 0] - x0) / voxel_size[0])
    col = torch.floor((xyz[:, 1] - y0) / voxel_size[1])
    zb = torch.floor((xyz[:, 2] - z0) / dz)
    ok = torch.isfinite(xyz).all(1) & (row >= 0) & (row < grid[0]) & (col >= 0) & (col < grid[1]) \
        & (zb >= 0) & (zb < z_bins)
    return row.long(), col.long(), zb.long(), ok


def _scatter_max(values: torch.Tensor, index: torch.Tensor, size: int) -> torch.Tensor:
    """(N, C) -> (size, C) row maxima by index (N,) from -inf (rows no value reaches stay -inf)."""
    out = values.new_full((size, values.shape[1]), float('-inf'))
    return scatter_reduce_rows(out, index[:, None].expand_as(values), values, 'amax')


@ENCODERS.register_module()
class AxisFusionPCCN(nn.Module):
    """Points (x, y, z, intensity, ...) per sample -> BEV features (B, out_channels, H, W).

    ``point_cloud_range`` (x_min, y_min, z_min, x_max, y_max, z_max) in the LiDAR frame, ``voxel_size``
    (dx, dy) of a BEV cell, ``z_bins`` clusters per column, ``hidden`` the branch width.
    """

    def __init__(self, point_cloud_range: Sequence[float] = (-3.2, -3.2, -0.5, 3.2, 3.2, 2.5),
                 voxel_size: Sequence[float] = (0.05, 0.05), z_bins: int = 8, hidden: int = 32,
                 out_channels: int = 32, intensity_scale: float = 1 / 255.0):
        super().__init__()
        self.pc_range = tuple(float(v) for v in point_cloud_range)
        if len(self.pc_range) != 6 or not all(self.pc_range[k + 3] > self.pc_range[k] for k in range(3)):
            raise ValueError(f'AxisFusionPCCN point_cloud_range={point_cloud_range}: expected x_min, y_min, z_min, '
                             'x_max, y_max, z_max with each max > min')
        self.voxel_size = (float(voxel_size[0]), float(voxel_size[1]))
        self.grid = (round((self.pc_range[3] - self.pc_range[0]) / self.voxel_size[0]),
                     round((self.pc_range[4] - self.pc_range[1]) / self.voxel_size[1]))
        self.z_bins, self.intensity_scale, self.out_channels = int(z_bins), intensity_scale, out_channels
        self.xz_branch, self.yz_branch = _mlp(4, hidden), _mlp(4, hidden)
        self.fuse = nn.Linear(2 * hidden, out_channels)
        self.z_embed = nn.Embedding(self.z_bins, out_channels)
        self.norm = nn.LayerNorm(out_channels)
        self.dropped = 0  # points of the last call outside the range or not finite

    def cell_index(self, xyz: torch.Tensor):
        """Per point (row, col, z-bin) int64 and the in-range mask (floor rule, max edges excluded)."""
        return cell_index(xyz, self.pc_range, self.voxel_size, self.z_bins, self.grid)

    def forward(self, points: Sequence[torch.Tensor]) -> torch.Tensor:
        """points: B tensors (N_b, >= 4) -> (B, C, H, W); an empty scan gives an all-zero map."""
        h, w = self.grid
        device = self.fuse.weight.device
        batch = torch.cat([torch.full((len(p),), b, dtype=torch.long, device=device) for b, p in enumerate(points)])
        pts = torch.cat([p[:, :4].to(device=device, dtype=torch.float32) for p in points])
        row, col, zb, ok = self.cell_index(pts[:, :3])
        ok &= torch.isfinite(pts[:, 3])
        self.dropped = int((~ok).sum())
        pts, batch, row, col, zb = pts[ok], batch[ok], row[ok], col[ok], zb[ok]
        column = (batch * h + row) * w + col
        cluster = column * self.z_bins + zb
        uniq, inverse = torch.unique(cluster, return_inverse=True)
        mean = _scatter(pts[:, :3], inverse, len(uniq), 'mean')[inverse]
        off = pts[:, :3] - mean
        z, inten = pts[:, 2:3], pts[:, 3:4] * self.intensity_scale
        xz = self.xz_branch(torch.cat([off[:, 0:1], off[:, 2:3], z, inten], 1))
        yz = self.yz_branch(torch.cat([off[:, 1:2], off[:, 2:3], z, inten], 1))
        feat = torch.cat([_scatter(xz, inverse, len(uniq), 'amax'), _scatter(yz, inverse, len(uniq), 'amax')], 1)
        feat = self.fuse(feat) + self.z_embed(uniq % self.z_bins)
        cols, col_inverse = torch.unique(uniq // self.z_bins, return_inverse=True)
        cell = self.norm(_scatter(feat, col_inverse, len(cols), 'amax'))
        out = feat.new_zeros(len(points) * h * w, self.out_channels)
        out[cols] = cell
        return out.view(len(points), h, w, self.out_channels).permute(0, 3, 1, 2).contiguous()

    def forward_padded(self, points: torch.Tensor, num_points: torch.Tensor):
        """points (B, N_max, >= 4), the first ``num_points[b]`` rows of sample b valid -> ((B, C, H, W) as
        ``forward``, (B,) bool: the scan has a point in range). Static shapes: a cluster is named by its
        first point (a scatter-min over a (B * H * W * z_bins + 1) table; the extra row takes the dropped
        points), cluster and column maxima are scatter-max from -inf (ONNX ScatterElements, opset >= 18,
        has no ``include_self=False``), the mean a scatter-add sum over a count."""
        b, n = points.shape[:2]
        h, w = self.grid
        device = self.fuse.weight.device
        pts = points[..., :4].to(device=device, dtype=torch.float32).reshape(b * n, 4)
        valid = (torch.arange(n, device=device)[None] < num_points.to(device)[:, None]).reshape(b * n)
        row, col, zb, ok = self.cell_index(pts[:, :3])
        ok = ok & valid & torch.isfinite(pts[:, 3])
        pts = torch.where(ok[:, None], pts, torch.zeros_like(pts))  # dropped points: finite, in the dump rows
        n_cols = b * h * w
        batch = torch.arange(b, device=device)[:, None].expand(b, n).reshape(b * n)
        column = torch.where(ok, (batch * h + row) * w + col, torch.full_like(row, n_cols))
        cluster = column * self.z_bins + torch.where(ok, zb, torch.zeros_like(zb))
        idx = torch.arange(b * n, device=device)
        first = torch.full((n_cols * self.z_bins + 1,), b * n, dtype=torch.long, device=device)
        rep = scatter_reduce_rows(first, cluster, idx, 'amin')[cluster]  # (B * N,) the cluster's row
        ones = torch.ones_like(pts[:, 0])
        count = ones.new_zeros(b * n).scatter_add(0, rep, ones)
        mean = (pts.new_zeros(b * n, 3).scatter_add(0, rep[:, None].expand(-1, 3), pts[:, :3]) / count[:, None])[rep]
        off = pts[:, :3] - mean
        z, inten = pts[:, 2:3], pts[:, 3:4] * self.intensity_scale
        xz = self.xz_branch(torch.cat([off[:, 0:1], off[:, 2:3], z, inten], 1))
        yz = self.yz_branch(torch.cat([off[:, 1:2], off[:, 2:3], z, inten], 1))
        feat = torch.cat([_scatter_max(xz, rep, b * n)[rep], _scatter_max(yz, rep, b * n)[rep]], 1)
        feat = self.fuse(feat) + self.z_embed(zb.clamp(0, self.z_bins - 1))  # per point, its cluster's value
        cell = _scatter_max(feat, column, n_cols + 1)[:n_cols]
        occupied = ones.new_zeros(n_cols + 1).scatter_add(0, column, ones)[:n_cols] > 0
        cell = torch.where(occupied[:, None], self.norm(cell), torch.zeros_like(cell))
        bev = cell.view(b, h, w, self.out_channels).permute(0, 3, 1, 2).contiguous()
        return bev, ok.view(b, n).any(1)
