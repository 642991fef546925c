"""Camera depth: LiDAR depth targets, the depth classifier, and depth-weighted spatial cross-attention."""
import numpy as np
import pytest
import torch

import bevstack.models  # noqa: F401
from bevstack.datasets.transforms.points_depth import PointsToDepth, project_depth
from bevstack.geometry import bev_aug_matrix
from bevstack.models.attention import project_reference_points
from bevstack.models.depth import DepthNet, depth_weights
from bevstack.registry import ATTENTION, NECKS
from test_model_spatial_cross import IMG_HW, _ego2img_front_back, _feats, _pillars


def test_project_depth_keeps_the_nearest_point_of_each_cell():
    ego2img = _ego2img_front_back()[0].double().numpy()  # front / back cameras at 1.5 m height
    pts = np.array([[10.0, 0.0, 1.5], [20.0, 0.0, 1.5], [-5.0, 0.0, 1.5], [0.5, 0.0, 1.5]])  # ahead x2, behind, too near
    depth = project_depth(pts, ego2img, IMG_HW, downsample=4, min_depth=1.0, max_depth=60.0)
    assert depth.shape == (2, 8, 12)
    # principal point (24, 16) -> cell (16 // 4, 24 // 4) = (4, 6); the 10 m point hides the 20 m one
    assert depth[0, 4, 6] == pytest.approx(10.0) and depth[1, 4, 6] == pytest.approx(5.0)
    assert (depth > 0).sum() == 2  # the 0.5 m point is below min_depth


def test_points_to_depth_follows_the_bev_augmentation(tmp_path):
    pts = np.array([[12.0, 3.0, 1.0, 0, 0], [8.0, -2.0, 0.5, 0, 0], [-9.0, 1.0, 1.2, 0, 0]], np.float32)
    pts.tofile(tmp_path / 'sweep.pcd.bin')
    ego2img = _ego2img_front_back()[0].double().numpy()
    results = dict(token='t', data_root=str(tmp_path), lidar_path='sweep.pcd.bin', lidar2ego=np.eye(4),
                   img_shape=[IMG_HW, IMG_HW], ego2img=ego2img)
    plain = PointsToDepth(downsample=4)(dict(results))['gt_depth']
    aug = bev_aug_matrix(rotation=0.3, scale=1.0, flip_y=True)
    augmented = PointsToDepth(downsample=4)(dict(results, bev_aug=aug, ego2img=ego2img @ np.linalg.inv(aug)))
    assert (plain > 0).sum() == 3
    assert np.allclose(augmented['gt_depth'], plain)  # points and cameras moved together


def test_missing_lidar_file_names_file_and_token(tmp_path):
    results = dict(token='tok42', data_root=str(tmp_path), lidar_path='nope.pcd.bin', lidar2ego=np.eye(4),
                   img_shape=[IMG_HW], ego2img=np.eye(4)[None])
    with pytest.raises(Exception, match='nope.pcd.bin.*tok42'):
        PointsToDepth()(results)


def test_depth_weights_pick_the_probability_at_the_projected_depth():
    probs = torch.zeros(1, 1, 10, 4, 4)  # 10 bins of 1 m over [0, 10)
    probs[0, 0, 6] = 1.0  # every pixel is sure: 6-7 m
    locs = torch.full((1, 1, 3, 1, 2), 0.5)  # image centre
    depth = torch.tensor([6.5, 2.5, 7.0]).view(1, 1, 3, 1)
    w = depth_weights(probs, locs, depth, (0.0, 10.0))
    assert w.shape == (1, 1, 3, 1)
    assert w[0, 0, 0, 0] == pytest.approx(1.0) and w[0, 0, 1, 0] == 0 and w[0, 0, 2, 0] == pytest.approx(0.5)


def test_depth_net_learns_the_lidar_bins_and_checks_the_stride():
    torch.manual_seed(0)
    net = NECKS.build(dict(type='DepthNet', in_channels=8, mid_channels=8, depth_range=(1.0, 11.0), num_bins=5))
    feats = [torch.randn(1, 2, 8, 6, 6)]
    gt = torch.rand(1, 2, 6, 6) * 10 + 1
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        loss = net.loss(net(feats), gt)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first
    with pytest.raises(ValueError, match='PointsToDepth.downsample'):
        net.loss(net(feats), torch.ones(1, 2, 3, 3))


def test_a_point_at_the_wrong_depth_reads_nothing():
    torch.manual_seed(0)
    sca = ATTENTION.build(dict(type='SpatialCrossAttention', embed_dims=16, num_cams=2, num_levels=2, num_points=2,
                               num_heads=2, num_z_anchors=2, dropout=0.0)).eval()
    ref = _pillars([[10.0, 0.0], [20.0, 1.0]])
    ego2img = _ego2img_front_back()
    feats, query = _feats(), torch.randn(1, 2, 16)
    _, _, cam_depth = project_reference_points(ref, ego2img, IMG_HW, return_depth=True)
    probs = torch.zeros(1, 2, 30, 8, 12)
    probs[:, :, 4] = 1.0  # every pixel says 9-11 m (bins of 2 m from 1 m)
    out = sca(query, feats, ref, ego2img, IMG_HW, depth=dict(probs=probs, range=(1.0, 61.0)))
    empty = sca(query, feats, ref, ego2img, IMG_HW, depth=dict(probs=torch.zeros_like(probs), range=(1.0, 61.0)))
    assert cam_depth[0, 0, 0, 0] == pytest.approx(10.0, abs=1e-4)
    assert torch.allclose(out[0, 1], empty[0, 1], atol=1e-6)  # the 20 m pillar reads nothing
    assert not torch.allclose(out[0, 0], empty[0, 0])  # the 10 m pillar reads the camera
