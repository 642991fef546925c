"""QuantifyBEVEncoder: raster convention, shapes, gradients, camera locality, attention swap."""
import numpy as np
import pytest
import torch

import bevstack.models  # noqa: F401
from bevstack.geometry import bev_grid_to_ego
from bevstack.registry import ENCODERS
from test_model_spatial_cross import IMG_HW, _ego2img_front_back

DIMS = 16


def _tiny_cfg(**overrides):
    cfg = dict(type='QuantifyBEVEncoder', embed_dims=DIMS, bev_h=6, bev_w=4,
               pc_range=(-20.0, -10.0, -1.0, 20.0, 10.0, 3.0), num_layers=2,
               num_points_in_pillar=2, self_attn=dict(type='QuantifyAttention', num_heads=2),
               cross_attn=dict(type='SpatialCrossAttention', num_points=2, num_heads=2,
                               dropout=0.0),
               ffn_dims=32, num_cams=2, num_levels=2, dropout=0.0)
    cfg.update(overrides)
    return cfg


def _feats(batch=1):
    return [torch.randn(batch, 2, DIMS, 8, 12), torch.randn(batch, 2, DIMS, 4, 6)]


def test_reference_points_follow_the_raster_convention():
    enc = ENCODERS.build(_tiny_cfg())
    assert (enc.embed_dims, enc.bev_h, enc.bev_w) == (DIMS, 6, 4)
    assert enc.pc_range == (-20.0, -10.0, -1.0, 20.0, 10.0, 3.0)
    ref = enc.ref_points_3d[0].view(6, 4, 2, 3).numpy()
    centres = bev_grid_to_ego((-20.0, -10.0, 20.0, 10.0), (6, 4))
    np.testing.assert_allclose(ref[:, :, 0, :2], centres, atol=1e-5)
    np.testing.assert_allclose(ref[0, 0, :, 2], [0.0, 2.0], atol=1e-6)


@pytest.mark.parametrize('self_attn', ['QuantifyAttention', 'MultiheadAttention'])
@pytest.mark.parametrize('pos', ['learned', 'sine'])
def test_shapes_and_gradients(self_attn, pos):
    torch.manual_seed(0)
    enc = ENCODERS.build(_tiny_cfg(self_attn=dict(type=self_attn, num_heads=2),
                                   positional_encoding=pos))
    feats = [f.requires_grad_() for f in _feats(batch=2)]
    bev = enc(feats, _ego2img_front_back(batch=2), IMG_HW)
    assert bev.shape == (2, DIMS, 6, 4)
    (bev * torch.randn_like(bev)).sum().backward()
    for name, param in enc.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name
    assert all(f.grad.abs().sum() > 0 for f in feats)


def test_one_layer_bev_cell_reads_only_its_cameras():
    """Rows with x < 0 are behind the ego: with one layer they depend on the back camera only."""
    torch.manual_seed(0)
    enc = ENCODERS.build(_tiny_cfg(num_layers=1)).eval()
    feats, ego2img = _feats(), _ego2img_front_back()
    bev = enc(feats, ego2img, [IMG_HW, IMG_HW])
    changed = [f.clone() for f in feats]
    for f in changed:
        f[:, 0] = torch.randn_like(f[:, 0])  # new front-camera features
    bev2 = enc(changed, ego2img, IMG_HW)
    rows_x = bev_grid_to_ego((-20.0, -10.0, 20.0, 10.0), (6, 4))[:, 0, 0]
    behind, ahead = rows_x < -5, rows_x > 5
    torch.testing.assert_close(bev2[..., behind, :], bev[..., behind, :])
    assert not torch.allclose(bev2[..., ahead, :], bev[..., ahead, :])


def test_bad_configs_and_inputs_are_clear_errors():
    with pytest.raises(Exception, match='num_cams'):
        ENCODERS.build(_tiny_cfg(cross_attn=dict(type='SpatialCrossAttention', num_cams=6)))
    with pytest.raises(Exception, match='positional_encoding'):
        ENCODERS.build(_tiny_cfg(positional_encoding='fourier'))
    enc = ENCODERS.build(_tiny_cfg())
    with pytest.raises(ValueError, match='img_shape'):
        enc(_feats(), _ego2img_front_back(), [(32, 48), (64, 96)])


def test_encoder_flops_on_meta_device_drop_with_quantify():
    """The benchmark's whole-encoder count runs on the meta device (no data is allocated)."""
    from bevstack.benchmarks.attention import measure_encoder
    small = dict(embed_dims=32, bev_h=20, bev_w=20, num_layers=1, ffn_dims=64)
    std = measure_encoder('standard', img_hw=(64, 96), **small)
    quant = measure_encoder('quantify', img_hw=(64, 96), **small)
    assert std > quant > 0


def test_bfloat16_autocast_stays_close_to_float32():
    """Projection and sampling run in float32 under autocast (u*d overflows half precision)."""
    torch.manual_seed(0)
    enc = ENCODERS.build(_tiny_cfg()).eval()
    feats, ego2img = _feats(), _ego2img_front_back()
    ref = enc(feats, ego2img, IMG_HW)
    with torch.autocast('cpu', dtype=torch.bfloat16):
        low = enc(feats, ego2img, IMG_HW)
    torch.testing.assert_close(low.float(), ref, atol=0.05, rtol=0.05)
