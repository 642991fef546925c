"""CoarseFineSampler and SparseFeaturePulling (issue 24 sections 3, 7, 8)."""
import numpy as np
import pytest
import torch

from bevstack.config.errors import ConfigError
from bevstack.models.encoders import CoarseFineSampler, SparseFeaturePulling
from bevstack.registry import ENCODERS


def test_coarse_indices_are_unique_and_in_range():
    s = CoarseFineSampler((20, 30), n_coarse=100, n_fine=80, n_anchor=5, fine_patch_size=3)
    g = torch.Generator().manual_seed(0)
    for mode in ('rnd_pillars', 'regular_pillars', 'lidar'):
        s.coarse_mode = mode
        lidar = torch.zeros(2, 20, 30, dtype=torch.bool)
        lidar[:, 3, 4:9] = True
        idx = s.coarse(2, training=True, lidar_mask=lidar, generator=g)
        assert idx.shape == (2, 100)
        for row in idx:
            assert len(set(row.tolist())) == 100 and row.min() >= 0 and row.max() < 600
        if mode == 'lidar':
            assert set(range(94, 99)) <= set(idx[0].tolist())  # every LiDAR cell is taken first
    assert s.coarse(1, training=False).shape == (1, 600)  # dense at validation


def test_fine_set_equals_a_brute_force_window_union():
    h, w, k = 12, 15, 3
    s = CoarseFineSampler((h, w), n_coarse=40, n_fine=h * w, n_anchor=4, fine_patch_size=k)
    g = torch.Generator().manual_seed(1)
    coarse = s.coarse(1, generator=g)
    scores = torch.rand(1, 40, generator=g)
    mask = s.fine_mask(scores, coarse)[0].numpy()
    anchors = coarse[0][torch.argsort(scores[0], descending=True)[:4]].numpy()
    brute = set()
    for a in anchors:
        r, c = divmod(int(a), w)
        brute |= {rr * w + cc for rr in range(r - 1, r + 2) for cc in range(c - 1, c + 2) if 0 <= rr < h and 0 <= cc < w}
    assert set(np.nonzero(mask)[0].tolist()) == brute
    s.n_fine = len(brute)
    assert set(s.fine(scores, coarse, generator=g)[0].tolist()) == brute  # capped exactly at the set
    s.n_fine = len(brute) + 7
    fine = s.fine(scores, coarse, generator=g)[0].tolist()
    assert brute <= set(fine) and len(set(fine)) == len(brute) + 7  # random fill, unique
    s.n_fine = 3
    assert set(s.fine(scores, coarse, generator=g)[0].tolist()) <= brute  # a random subset


def test_sampler_config_errors_name_the_key():
    with pytest.raises(ConfigError, match='n_coarse=700'):
        CoarseFineSampler((20, 30), n_coarse=700)
    with pytest.raises(ConfigError, match='n_fine=601'):
        CoarseFineSampler((20, 30), n_coarse=10, n_fine=601, n_anchor=5)
    with pytest.raises(ConfigError, match="coarse_mode='voxels'"):
        CoarseFineSampler((20, 30), n_coarse=10, n_fine=10, n_anchor=5, coarse_mode='voxels')
    built = ENCODERS.build(dict(type='CoarseFineSampler', bev_size=(200, 200)))
    assert (built.n_coarse, built.n_fine, built.n_anchor, built.fine_patch_size) == (2500, 2500, 100, 9)


def _bilinear(img, u, v):
    """numpy bilinear sample of img (C, H, W) at pixel (u, v), align_corners=False, zero padding."""
    c, h, w = img.shape
    x, y = u - 0.5, v - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    out = np.zeros(c)
    for dx in (0, 1):
        for dy in (0, 1):
            xx, yy = x0 + dx, y0 + dy
            wgt = (1 - abs(x - xx)) * (1 - abs(y - yy))
            if 0 <= xx < w and 0 <= yy < h:
                out += wgt * img[:, yy, xx]
    return out


def test_sparse_pulling_equals_a_numpy_projection_reference():
    torch.manual_seed(0)
    pc_range, size = (-4.0, -4.0, -1.0, 4.0, 4.0, 2.0), (8, 8)
    pull = SparseFeaturePulling(pc_range, size, in_channels=5, out_channels=6, n_heights=3)
    img_hw, fh, fw = (32, 48), 8, 12
    feats = torch.randn(1, 2, 5, fh, fw)
    # two cameras looking along +x and -x, 0.5 m up; the intrinsic maps to the feature-map size
    k = np.array([[fw / 2, 0, fw / 2], [0, fw / 2, fh / 2], [0, 0, 1]]) * np.array([[img_hw[1] / fw], [img_hw[0] / fh], [1]])
    ego2img = []
    for yaw in (0.0, np.pi):
        axes = np.array([[-np.sin(yaw), np.cos(yaw), 0], [0, 0, -1], [np.cos(yaw), np.sin(yaw), 0]])  # rows: cam x, y, z
        m = np.eye(4)
        m[:3, :3] = k @ axes
        m[:3, 3] = k @ (-axes @ np.array([0, 0, 0.5]))
        ego2img.append(m)
    ego2img = torch.tensor(np.stack(ego2img)[None], dtype=torch.float32)
    cells = torch.tensor([[0, 9, 27, 36, 63, 50]])
    got, seen = pull.pull(feats, ego2img, img_hw, cells)
    pts = pull.pillars[cells[0]].numpy()
    fmap = feats[0].numpy()
    for i in range(cells.shape[1]):
        for z in range(3):
            acc, n = np.zeros(5), 0
            for cam in range(2):
                p = ego2img[0, cam].numpy() @ np.r_[pts[i, z], 1.0]
                if p[2] <= 1e-5:
                    continue
                u, v = p[0] / p[2], p[1] / p[2]
                if 0 <= u <= img_hw[1] and 0 <= v <= img_hw[0]:
                    acc += _bilinear(fmap[cam], u / img_hw[1] * fw, v / img_hw[0] * fh)
                    n += 1
            assert bool(seen[0, i, z]) == (n > 0)
            np.testing.assert_allclose(got[0, i, z].numpy(), acc / max(n, 1), atol=1e-5)
    assert seen.any()


def test_a_point_behind_every_camera_gets_zero_features_and_no_mask():
    pull = SparseFeaturePulling((-2.0, -2.0, 0.0, 2.0, 2.0, 1.0), (4, 4), in_channels=3, out_channels=4, n_heights=2)
    feats = torch.randn(1, 1, 3, 6, 8)
    ego2img = torch.eye(4)[None, None].clone()  # a camera at the origin looking along +x (f = 16 px)
    ego2img[..., :3, :3] = torch.tensor([[16.0, -16.0, 0.0], [12.0, 0.0, -16.0], [1.0, 0.0, 0.0]])
    cells = torch.tensor([[0, 1, 14]])  # rows 0 (x = -1.5) behind; row 3 (x = 1.5) in front
    point_feats, seen = pull.pull(feats, ego2img, (24, 32), cells)
    assert not seen[0, :2].any() and (point_feats[0, :2] == 0).all()
    bev, mask = pull(feats, ego2img, (24, 32), cells)
    assert bev.shape == (1, 4, 4, 4) and not mask[0, 0, 0] and not mask[0, 0, 1]
    assert (bev[0, :, 0, 0] == 0).all() and mask[0, 3, 2] and mask.sum() == 1 and seen[0, 2].all()
