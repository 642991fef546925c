"""AxisFusionPCCN: invariant to point order, the floor cell rule on boundaries, empty cells zero."""
import pytest
import torch

from bevstack.models.encoders import AxisFusionPCCN
from bevstack.registry import ENCODERS

RANGE = (0.0, 0.0, 0.0, 4.0, 4.0, 2.0)  # with 0.5 m cells: boundaries are exact in binary


def _encoder():
    torch.manual_seed(0)
    return ENCODERS.build(dict(type='AxisFusionPCCN', point_cloud_range=RANGE, voxel_size=(0.5, 0.5), z_bins=4,
                               hidden=8, out_channels=6)).eval()


def _points(n, seed):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(n, 4, generator=g) * torch.tensor([4.0, 4.0, 2.0, 255.0])
    return pts


def test_invariant_to_point_order():
    enc, pts = _encoder(), _points(300, 1)
    with torch.no_grad():
        a = enc([pts, pts[:50]])
        b = enc([pts[torch.randperm(300)], pts[:50].flip(0)])
    assert a.shape == (2, 6, 8, 8)
    torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)


def test_boundary_point_goes_to_the_floor_cell_and_empty_cells_are_zero():
    enc = _encoder()
    pts = torch.tensor([[1.5, 2.0, 0.5, 10.0],    # on the row 3 / col 4 boundaries -> (3, 4)
                        [0.0, 0.0, 0.0, 10.0],    # the min corner -> (0, 0)
                        [4.0, 1.0, 0.5, 10.0],    # on x_max: out of range
                        [float('nan'), 1.0, 1.0, 1.0]])
    row, col, zb, ok = enc.cell_index(pts[:, :3])
    assert ok.tolist() == [True, True, False, False] and (row[0], col[0], zb[0]) == (3, 4, 1)
    with torch.no_grad():
        out = enc([pts])
    assert enc.dropped == 2
    occupied = out[0].abs().sum(0) > 0
    assert occupied.nonzero().tolist() == [[0, 0], [3, 4]]
    assert (out[0][:, ~occupied] == 0).all()


def test_empty_scan_gives_a_zero_map():
    with torch.no_grad():
        out = _encoder()([torch.zeros(0, 4), _points(20, 2)])
    assert out.shape == (2, 6, 8, 8) and (out[0] == 0).all() and (out[1] != 0).any()


def test_bad_range_is_named():
    with pytest.raises(ValueError, match='point_cloud_range'):
        AxisFusionPCCN(point_cloud_range=(0, 0, 0, -1, 1, 1))
