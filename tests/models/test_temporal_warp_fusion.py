"""Ego-motion BEV warping and the temporal fusion modules."""
import numpy as np
import pytest
import torch

from bevstack import geometry
from bevstack.models.temporal.bev_warp import bev_cell_centers, relative_pose, warp_bev
from bevstack.models.temporal.fusion import ConcatConvFusion, TemporalSelfAttention

BEV_RANGE = (-25.0, -20.0, 25.0, 20.0)  # 0.5 m cells
SHAPE = (100, 80)


def _pose(yaw, xy):
    return geometry.make_transform([xy[0], xy[1], 0.0], geometry.yaw_to_quat(yaw))


def _blob(center_xy, sigma=1.0):
    """(1, 1, H, W) Gaussian feature centred on an ego (x, y)."""
    cells = bev_cell_centers(BEV_RANGE, SHAPE)  # (H, W, 2)
    d2 = ((cells - torch.as_tensor(center_xy, dtype=torch.float64)) ** 2).sum(-1)
    return torch.exp(-d2 / (2 * sigma ** 2)).float()[None, None]


def _centroid(feat):
    cells = bev_cell_centers(BEV_RANGE, SHAPE).float()
    w = feat[0, 0]
    return (cells * w[..., None]).sum((0, 1)) / w.sum()


def test_pure_forward_motion_shifts_rows_exactly():
    prev, cur = _pose(0.0, (0.0, 0.0)), _pose(0.0, (2.0, 0.0))  # ego drove 2 m = 4 rows along +x
    feat = torch.zeros(1, 1, *SHAPE)
    feat[0, 0, 60, 30] = 1.0
    rel = relative_pose(torch.as_tensor(prev)[None], torch.as_tensor(cur)[None])
    out, inside = warp_bev(feat, rel, BEV_RANGE)
    assert out[0, 0, 56, 30] == pytest.approx(1.0, abs=1e-5) and out.sum() == pytest.approx(1.0, abs=1e-5)
    assert inside[0, 0, -4:].sum() == 0 and inside[0, 0, :-4].all()  # the new strip ahead is unseen


@pytest.mark.parametrize('flip_y,aug_rot', [(False, 0.0), (True, 0.35)])
def test_static_point_stays_on_its_world_location(flip_y, aug_rot):
    prev, cur = _pose(0.3, (10.0, 20.0)), _pose(0.7, (13.0, 21.5))  # translation and rotation
    aug = geometry.bev_aug_matrix(rotation=aug_rot, flip_y=flip_y)
    world = np.array([[16.0, 26.0, 0.0]])
    in_prev = geometry.transform_points(aug @ geometry.invert_transform(prev), world)[0, :2]
    in_cur = geometry.transform_points(aug @ geometry.invert_transform(cur), world)[0, :2]
    assert np.linalg.norm(in_prev - in_cur) > 3  # the point really moved in the ego frame
    t = lambda m: torch.as_tensor(m)[None]  # noqa: E731
    rel = relative_pose(t(prev), t(cur), t(aug), t(aug))
    out, _ = warp_bev(_blob(in_prev), rel, BEV_RANGE)
    assert torch.allclose(_centroid(out).double(), torch.as_tensor(in_cur), atol=0.05)
    assert out.max() > 0.9  # the peak survives the resampling


def test_warp_in_channel_groups_equals_warping_each_channel():
    """warp_bev samples C >= 16 channels in groups sharing one grid; each channel is what it would be alone."""
    torch.manual_seed(0)
    feat = torch.randn(2, 32, *SHAPE)
    poses = [(_pose(0.1, (1.0, 2.0)), _pose(0.3, (3.5, 2.5))), (_pose(-0.2, (0.0, 0.0)), _pose(0.0, (1.2, -0.7)))]
    rel = torch.stack([relative_pose(torch.as_tensor(p)[None], torch.as_tensor(c)[None])[0] for p, c in poses])
    grouped, inside = warp_bev(feat, rel, BEV_RANGE)
    alone = torch.cat([warp_bev(feat[:, i:i + 1], rel, BEV_RANGE)[0] for i in range(32)], 1)
    assert torch.allclose(grouped, alone, atol=1e-6) and grouped.abs().sum() > 0
    assert warp_bev(feat, rel, BEV_RANGE, need_mask=False)[1] is None and inside.shape == (2, 1, *SHAPE)


def test_warp_rejects_bad_shapes():
    with pytest.raises(ValueError, match='prev2cur'):
        warp_bev(torch.zeros(2, 1, 4, 4), torch.eye(4)[None], BEV_RANGE)


def _inputs(b=2, k=3, c=8, h=6, w=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    cur = torch.randn(b, c, h, w, generator=g)
    hist = torch.randn(b, k, c, h, w, generator=g)
    valid = torch.tensor([[False, True, True], [False, False, True]])[:b, :k]
    return cur, hist, valid


@pytest.mark.parametrize('cls', [TemporalSelfAttention, ConcatConvFusion])
def test_fresh_fusion_is_identity_then_uses_only_valid_frames(cls):
    cur, hist, valid = _inputs()
    fusion = cls(embed_dims=8, num_history=3)
    assert torch.equal(fusion(cur, hist, valid), cur)  # zero-initialised last projection
    torch.manual_seed(1)
    for p in fusion.parameters():
        torch.nn.init.normal_(p, std=0.3)
    out = fusion(cur, hist, valid)
    changed = hist.clone()
    changed[~valid] = torch.randn_like(changed[~valid]) * 10  # masked frames: no effect
    assert torch.allclose(fusion(cur, changed, valid), out, atol=1e-5)
    changed = hist.clone()
    changed[:, -1] += 1.0  # the newest (valid) frame: an effect
    assert not torch.allclose(fusion(cur, changed, valid), out, atol=1e-3)
    out.sum().backward()
    assert all(p.grad is not None for p in fusion.parameters())


def test_temporal_self_attention_reads_its_own_cell_of_each_valid_frame():
    cur, hist, valid = _inputs()
    tsa = TemporalSelfAttention(embed_dims=8, num_history=3, num_heads=2, num_points=2, value_dims=8)
    with torch.no_grad():
        tsa.sampling_offsets.bias.zero_()  # every point on the query's own cell centre
        for lin in (tsa.value_proj, tsa.output_proj):
            lin.weight.copy_(torch.eye(8))
            lin.bias.zero_()
    out = tsa(cur, hist, valid)
    frames = torch.cat([hist, cur[:, None]], 1)
    ok = torch.cat([valid, torch.ones(2, 1, dtype=torch.bool)], 1).float()  # uniform weights on valid frames
    mean = (frames * ok[:, :, None, None, None]).sum(1) / ok.sum(1)[:, None, None, None]
    assert torch.allclose(out, cur + mean, atol=1e-5)


def test_fusion_checks_num_history():
    cur, hist, valid = _inputs()
    with pytest.raises(ValueError, match='num_history=4'):
        ConcatConvFusion(embed_dims=8, num_history=4)(cur, hist, valid)


def test_sample_frames_equals_the_deformable_sampler():
    from bevstack.models.attention.deformable import ms_deform_sample
    from bevstack.models.temporal.fusion import sample_frames
    g = torch.Generator().manual_seed(0)
    values = torch.randn(3, 2, 2, 4, 6, 5, generator=g)  # (L, B, M, D, H, W)
    loc = torch.rand(2, 7, 2, 3, 2, 2, generator=g) * 1.2 - 0.1
    w = torch.rand(2, 7, 2, 3, 2, generator=g)
    assert torch.allclose(sample_frames(values, loc, w), ms_deform_sample(list(values), loc, w), atol=1e-5)


def _smooth_field(c, seed=0):
    """(1, c, H, W) low-frequency features (bilinear re-interpolation of them is nearly exact)."""
    g = torch.Generator().manual_seed(seed)
    cells = bev_cell_centers(BEV_RANGE, SHAPE).float()  # (H, W, 2)
    freq, phase = torch.rand(c, 2, generator=g) * 0.15, torch.rand(c, generator=g) * 6.28
    return torch.sin(cells @ freq.T + phase).permute(2, 0, 1)[None]


@pytest.mark.parametrize('random_offsets', [False, True])
def test_folded_sampling_equals_warp_then_sample(random_offsets):
    """TemporalSelfAttention reading the unwarped history at pose-moved locations equals reading the
    warp_bev-aligned history: exactly on cell centres (the default ring offsets are whole cells),
    within bilinear re-interpolation error for off-centre offsets on smooth features."""
    from bevstack.models.temporal.bev_warp import normalised_cur2prev  # noqa: F401  (public helper)
    c, k = 8, 3
    hist = torch.cat([_smooth_field(c, seed=s) for s in range(k)])[None]  # (1, k, C, H, W)
    cur = _smooth_field(c, seed=9)
    valid = torch.tensor([[False, True, True]])
    poses = [_pose(0.15 * s, (2.0 * s, -0.7 * s)) for s in range(k + 1)]  # ego turning and driving
    prev2cur = torch.stack([torch.as_tensor(np.linalg.inv(poses[-1]) @ poses[s]) for s in range(k)])[None]
    tsa = TemporalSelfAttention(embed_dims=c, num_history=k, num_heads=4, num_points=2, value_dims=8).eval()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for lin in (tsa.attention_weights, tsa.output_proj, tsa.value_proj):
            lin.weight.copy_(torch.randn(lin.weight.shape, generator=g) * 0.3)
        if random_offsets:
            tsa.sampling_offsets.weight.copy_(torch.randn(tsa.sampling_offsets.weight.shape, generator=g) * 0.2)
        aligned, inside = warp_bev(hist[0], prev2cur[0], BEV_RANGE)
        reference = tsa(cur, aligned[None], valid)
        values = tsa.project_frames(hist[0])[None]  # what the streaming cache stores per frame
        folded = tsa.forward_folded(cur, values, aligned[None, -1], valid, prev2cur, BEV_RANGE)
    # away from the raster borders: a location off the current raster (or next to a cell outside a
    # previous one) reads zeros / zero-blended values from the aligned history, while the folded
    # sampling reads the previous raster at the exact point
    outside = 1.0 - inside.min(0, keepdim=True).values  # (1, 1, H, W)
    outside[..., :1, :], outside[..., -1:, :], outside[..., :, :1], outside[..., :, -1:] = 1, 1, 1, 1
    keep = torch.nn.functional.max_pool2d(outside, 7, stride=1, padding=3) == 0  # 3 cells clear
    err = (folded - reference).abs()[keep.expand_as(cur)]
    assert keep.float().mean() > 0.5
    assert (reference - cur).abs().mean() > 0.05  # the history really contributes
    if random_offsets:
        assert err.max() < 5e-3 and err.mean() < 2e-4, (err.max(), err.mean())
    else:
        assert err.max() < 1e-4, err.max()
