"""img_precision='bf16': the image backbone + neck under bfloat16 autocast, fp32 features out,
close to the fp32 model, gradients in fp32; a device without native bf16 falls back to fp32."""
import logging

import pytest
import torch

import bevstack.models  # noqa: F401
import test_heads_detector as hd
from bevstack.models.utils import precision
from bevstack.registry import DETECTORS

TINY = 'configs/quantify/quantify_r18_synthetic_tiny.py'


def _pair(img_precision):
    cfg = hd.shrink(hd.model_section(TINY)['model'])
    torch.manual_seed(0)
    ref = DETECTORS.build(dict(cfg, img_precision=None)).eval()  # the tiny config itself asks for bf16
    torch.manual_seed(0)
    low = DETECTORS.build(dict(cfg, img_precision=img_precision)).eval()
    return ref, low


@pytest.mark.skipif(not precision.bf16_native(torch.device('cpu')), reason='this CPU has no native bfloat16')
def test_bf16_backbone_gives_fp32_features_close_to_fp32_and_fp32_gradients():
    ref, low = _pair('bf16')
    batch = hd.tiny_batch()
    with torch.no_grad():
        a, b = ref.extract_bev(dict(batch)), low.extract_bev(dict(batch))
    assert b.dtype == torch.float32 and not torch.equal(a, b)  # the backbone really ran in bf16
    assert (a - b).norm() / a.norm() < 0.05
    low.train()
    sum(v for k, v in low(batch, mode='loss').items() if 'loss' in k).backward()
    grad = low.img_backbone.conv1.weight.grad
    assert grad is not None and grad.dtype == torch.float32 and torch.isfinite(grad).all()


def test_without_native_bf16_the_model_runs_fp32_and_says_so(monkeypatch, caplog):
    monkeypatch.setattr(precision, 'bf16_native', lambda device: False)
    monkeypatch.setattr(precision, '_warned', set())
    ref, low = _pair('bf16')
    batch = hd.tiny_batch()
    with caplog.at_level(logging.WARNING), torch.no_grad():
        assert torch.equal(ref.extract_bev(dict(batch)), low.extract_bev(dict(batch)))
    assert 'no native bfloat16' in caplog.text


def test_unknown_precision_fails_with_the_choices():
    cfg = hd.shrink(hd.model_section(TINY)['model'])
    with pytest.raises(Exception, match=r"img_precision must be one of \(None, 'fp32', 'bf16'\), got 'fp16'"):
        DETECTORS.build(dict(cfg, img_precision='fp16'))


def _center_heads():
    from bevstack.registry import HEADS
    kw = dict(type='CenterDetHead', pc_range=(-8.0, -8.0, -1.0, 8.0, 8.0, 3.0), in_channels=16, mid_channels=16)
    torch.manual_seed(0)
    ref = HEADS.build(kw).eval()
    low = HEADS.build(dict(kw, conv_precision='bf16')).eval()
    low.load_state_dict(ref.state_dict())
    return ref, low


@pytest.mark.skipif(not precision.bf16_native(torch.device('cpu')), reason='this CPU has no native bfloat16')
def test_center_head_bf16_convs_give_fp32_outputs_close_to_fp32():
    ref, low = _center_heads()
    bev = torch.randn(2, 16, 20, 20)
    with torch.no_grad():
        a, b = ref(bev), low(bev)
    for key in ('heat_logits', 'reg', 'feats', 'attr_logits'):
        assert b[key].dtype == torch.float32 and not torch.equal(a[key], b[key])  # really ran in bf16
        assert (a[key] - b[key]).norm() / a[key].norm() < 0.05, key


def test_center_head_without_native_bf16_runs_fp32_and_a_bad_value_names_the_choices(monkeypatch, caplog):
    monkeypatch.setattr(precision, 'bf16_native', lambda device: False)
    monkeypatch.setattr(precision, '_warned', set())
    ref, low = _center_heads()
    bev = torch.randn(1, 16, 20, 20)
    with caplog.at_level(logging.WARNING), torch.no_grad():
        assert torch.equal(ref(bev)['reg'], low(bev)['reg'])
    assert "heads.det.conv_precision='bf16'" in caplog.text and 'CenterDetHead' in caplog.text
    from bevstack.registry import HEADS
    with pytest.raises(Exception, match=r"conv_precision must be one of \(None, 'fp32', 'bf16'\), got 'half'"):
        HEADS.build(dict(type='CenterDetHead', pc_range=(-8.0, -8.0, -1.0, 8.0, 8.0, 3.0), conv_precision='half'))
