"""Spatial cross-attention: projection validity, camera masking (Eq. 3), shapes and gradients."""
import numpy as np
import torch

import bevstack.models  # noqa: F401
from bevstack.geometry import camera_ego2img
from bevstack.models.attention import project_reference_points
from bevstack.registry import ATTENTION

IMG_HW = (32, 48)
# camera axes (x right, y down, z forward) expressed in the ego frame, as cam2ego rotations
FRONT = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)
BACK = np.array([[0, 0, -1], [1, 0, 0], [0, -1, 0]], dtype=np.float64)


def _ego2img_front_back(batch: int = 1) -> torch.Tensor:
    intrinsic = np.array([[24.0, 0, 24.0], [0, 24.0, 16.0], [0, 0, 1]])
    mats = []
    for rot in (FRONT, BACK):
        cam2ego = np.eye(4)
        cam2ego[:3, :3], cam2ego[:3, 3] = rot, (0.0, 0.0, 1.5)
        mats.append(camera_ego2img(intrinsic, cam2ego))
    return torch.tensor(np.stack(mats), dtype=torch.float32)[None].repeat(batch, 1, 1, 1)


def _pillars(xy) -> torch.Tensor:
    """(Nq, 2) ego x, y -> (1, Nq, 2, 3) pillars at heights 0.5 and 2.0 m."""
    xy = torch.tensor(xy, dtype=torch.float32)
    z = torch.tensor([0.5, 2.0])
    return torch.cat([xy[:, None, :].expand(-1, 2, -1), z[None, :, None].expand(len(xy), -1, -1)],
                     -1)[None]


def _build(dims=16):
    return ATTENTION.build(dict(type='SpatialCrossAttention', embed_dims=dims, num_cams=2,
                                num_levels=2, num_points=2, num_heads=2, num_z_anchors=2,
                                dropout=0.0)).eval()


def _feats(batch=1, dims=16):
    return [torch.randn(batch, 2, dims, 8, 12), torch.randn(batch, 2, dims, 4, 6)]


def test_projection_front_and_back():
    ref = _pillars([[10.0, 0.0], [-10.0, 0.0]])
    locs, valid = project_reference_points(ref, _ego2img_front_back(), IMG_HW)
    assert locs.shape == (1, 2, 2, 2, 2) and valid.shape == (1, 2, 2, 2)
    assert valid[0, 0, 0].all() and not valid[0, 0, 1].any()  # front sees x=+10 only
    assert valid[0, 1, 1].all() and not valid[0, 1, 0].any()  # back sees x=-10 only
    torch.testing.assert_close(locs[0, 0, 0, :, 0], torch.tensor([0.5, 0.5]))  # centred in u
    assert locs[0, 0, 0, 1, 1] < locs[0, 0, 0, 0, 1]  # the higher point is higher in the image


def test_projection_agrees_with_geometry_module():
    from bevstack.geometry import project_points
    torch.manual_seed(0)
    ego2img = _ego2img_front_back()
    pts = torch.randn(1, 20, 3, 3) * torch.tensor([15.0, 15.0, 2.0])
    locs, valid = project_reference_points(pts, ego2img, IMG_HW)
    for cam in range(2):
        uv, depth = project_points(ego2img[0, cam].double().numpy(), pts[0].reshape(-1, 3).numpy())
        inside = (depth > 1e-5) & (uv[:, 0] > 0) & (uv[:, 0] < IMG_HW[1]) & (uv[:, 1] > 0) \
            & (uv[:, 1] < IMG_HW[0])
        assert valid[0, cam].reshape(-1).tolist() == inside.tolist()
        expected = torch.tensor(uv / np.array([IMG_HW[1], IMG_HW[0]]), dtype=torch.float32)
        torch.testing.assert_close(locs[0, cam].reshape(-1, 2)[inside], expected[inside],
                                   rtol=1e-4, atol=1e-4)


def test_unseen_camera_contributes_nothing():
    torch.manual_seed(0)
    sca = _build()
    ref = _pillars([[10.0, 0.0], [-10.0, 0.0], [0.0, 30.0]])  # front-only, back-only, none
    query, ego2img = torch.randn(1, 3, 16), _ego2img_front_back()
    feats = _feats()
    out = sca(query, feats, ref, ego2img, IMG_HW)
    assert out.shape == (1, 3, 16)
    changed = [f.clone() for f in feats]
    for f in changed:
        f[:, 1] = torch.randn_like(f[:, 1]) * 10  # replace the back camera's features
    out2 = sca(query, changed, ref, ego2img, IMG_HW)
    torch.testing.assert_close(out2[:, 0], out[:, 0])  # front-only query: unchanged
    assert not torch.allclose(out2[:, 1], out[:, 1])  # back-only query: it reads the back camera
    torch.testing.assert_close(out[:, 2], sca.output_proj.bias.expand(1, 16))  # no hit: zero read


def test_mean_over_hit_cameras():
    """With identical cameras and features, two hits average to the single-camera read."""
    torch.manual_seed(0)
    sca = _build()
    front = _ego2img_front_back()[:, :1]
    ref = _pillars([[10.0, 1.0]])
    query, feats = torch.randn(1, 1, 16), _feats()
    same = [f[:, :1].repeat(1, 2, 1, 1, 1) for f in feats]
    both = sca(query, same, ref, front.repeat(1, 2, 1, 1), IMG_HW)
    blind = front.clone()
    blind[:, :, :3] *= -1  # flips the depth sign: that camera sees nothing
    one = sca(query, same, ref, torch.cat([front, blind], 1), IMG_HW)
    torch.testing.assert_close(both, one)


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    sca = _build().train()
    ref = _pillars([[10.0, 0.0], [-8.0, 2.0], [12.0, -3.0]]).repeat(2, 1, 1, 1)
    query = torch.randn(2, 3, 16, requires_grad=True)
    feats = [f.requires_grad_() for f in _feats(batch=2)]
    out = sca(query, feats, ref, _ego2img_front_back(batch=2), IMG_HW,
              query_pos=torch.randn(2, 3, 16))
    (out ** 2).sum().backward()
    for name, param in sca.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name
    assert all(f.grad.abs().sum() > 0 for f in feats)
    # (the query's own gradient is 0 at init: offset / weight layers start with zero weights)


def test_gathered_camera_read_equals_masked_read():
    """Sampling only the queries that hit a camera equals sampling all and masking."""
    torch.manual_seed(3)
    sca = _build()
    b, n_q, m, n_lvl, n_z, n_p = 2, 7, 2, 2, 2, 2
    values = [torch.randn(b, m, 8, 8, 12), torch.randn(b, m, 8, 4, 6)]
    ref_locs = torch.rand(b, n_q, n_z, 2)
    valid = torch.rand(b, n_q, n_z) > 0.5
    valid[1] = False
    valid[1, 3, 0] = True  # batch 1 hits one query only: padding rows must read nothing
    offsets = torch.randn(b, n_q, m, n_lvl, n_z, n_p, 2) * 0.05
    weights = torch.rand(b, n_q, m, n_lvl, n_z, n_p)
    cam_weight = valid.float() * torch.rand(b, n_q, n_z)  # e.g. a depth prior's weights
    gathered = sca._read_camera(values, ref_locs, valid, cam_weight, offsets, weights)
    masked = sca._sample(values, ref_locs, cam_weight, offsets, weights)
    torch.testing.assert_close(gathered, masked)
    assert gathered[1].abs().sum(-1).nonzero().flatten().tolist() == [3]
