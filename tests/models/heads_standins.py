"""Test-only stand-ins for the heads' tests: a small attention and batch/BEV makers.

The attention follows the ATTENTION interface of docs/architecture.md so the heads can be tested
without the model branch's modules; the detector tests use the real backbone/encoder/attention.
"""
import torch
import torch.nn as nn

from bevstack.registry import ATTENTION


@ATTENTION.register_module(name='HeadsTestAttention', force=True)
class HeadsTestAttention(nn.Module):
    """Plain ``nn.MultiheadAttention`` with the project's (query, key, value, query_pos, key_pos) call."""

    def __init__(self, embed_dims, num_heads, dropout=0.0):
        super().__init__()
        self.mha = nn.MultiheadAttention(embed_dims, num_heads, dropout=dropout, batch_first=True)

    def forward(self, query, key=None, value=None, query_pos=None, key_pos=None):
        key = query if key is None else key
        value = key if value is None else value
        q = query if query_pos is None else query + query_pos
        k = key if key_pos is None else key + key_pos
        return self.mha(q, k, value, need_weights=False)[0]


PC_RANGE = (-40.0, -40.0, -5.0, 40.0, 40.0, 3.0)
TEST_ATTN = dict(type='HeadsTestAttention')


def random_gt(num, seed=0, with_nan_velocity=False):
    """(num, 9) boxes inside PC_RANGE, labels, attrs and 12-step trajectories."""
    g = torch.Generator().manual_seed(seed)
    xy = (torch.rand(num, 2, generator=g) - 0.5) * 60
    z = torch.rand(num, 1, generator=g) - 1
    wlh = torch.rand(num, 3, generator=g) * 3 + 0.5
    yaw = (torch.rand(num, 1, generator=g) - 0.5) * 6
    vel = torch.randn(num, 2, generator=g)
    if with_nan_velocity and num:
        vel[0] = float('nan')
    boxes = torch.cat([xy, z, wlh, yaw, vel], 1)
    labels = torch.randint(0, 10, (num,), generator=g)
    attrs = torch.randint(-1, 8, (num,), generator=g)
    traj = torch.cumsum(torch.randn(num, 12, 2, generator=g), 1)
    mask = torch.rand(num, 12, generator=g) > 0.2
    return dict(gt_boxes=boxes, gt_labels=labels, gt_attrs=attrs, gt_traj=traj, gt_traj_mask=mask)


def make_targets(counts, seed=0):
    """Collated target lists (as docs/architecture.md's batch) for samples with ``counts`` boxes."""
    samples = [random_gt(n, seed + i) for i, n in enumerate(counts)]
    return {k: [s[k] for s in samples] for k in samples[0]}
