"""MiT backbone, SegFormer head and ImageSegmentor (issue 25 section 7): strides, dims, parameter
counts from the NVlabs constants, official parameter names loading through init_cfg."""
import pytest
import torch

import bevstack.models  # noqa: F401  (registers the components)
from bevstack.models.backbones.mix_transformer import ARCHS, MixVisionTransformer
from bevstack.registry import MODELS

E = {'b0': 256, 'b1': 256, 'b2': 768, 'b3': 768, 'b4': 768, 'b5': 768}


def _segmentor(arch, **kw):
    dims = ARCHS[arch][0]
    return MODELS.build(dict(type='ImageSegmentor', backbone=dict(type='MixVisionTransformer', arch=arch),
                             decode_head=dict(type='SegFormerHead', in_channels=list(dims), num_classes=3,
                                              embed_dim=E[arch]), **kw))


def _count(module):
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize('arch', ['b0', 'b1'])
def test_mit_outputs_at_strides_4_8_16_32(arch):
    out = MixVisionTransformer(arch).eval()(torch.randn(1, 3, 64, 96))
    dims = ARCHS[arch][0]
    assert [tuple(o.shape) for o in out] == [(1, dims[i], 64 // s, 96 // s) for i, s in enumerate((4, 8, 16, 32))]


@pytest.mark.parametrize('arch,encoder,total', [('b0', 3.32e6, 3.71e6), ('b3', 44.07e6, 47.22e6),
                                                ('b4', None, 64.00e6)])
def test_parameter_counts_match_the_constants(arch, encoder, total):
    with torch.device('meta'):
        model = _segmentor(arch)
    assert model.backbone.out_channels == list(ARCHS[arch][0])
    assert [len(getattr(model.backbone, f'block{i}')) for i in range(1, 5)] == list(ARCHS[arch][1])
    if encoder is not None:
        assert _count(model.backbone) == pytest.approx(encoder, rel=0.01)
    assert _count(model) == pytest.approx(total, rel=0.01)


def test_official_parameter_names_load_through_init_cfg(tmp_path):
    src = MixVisionTransformer('b0')
    state = dict(src.state_dict(), **{'head.weight': torch.zeros(1000, 256), 'head.bias': torch.zeros(1000)})
    for key in ('patch_embed1.proj.weight', 'patch_embed4.norm.bias', 'block1.0.attn.q.weight',
                'block1.0.attn.kv.weight', 'block1.0.attn.sr.weight', 'block1.1.attn.norm.weight',
                'block3.1.mlp.dwconv.dwconv.weight', 'block2.0.mlp.fc2.bias', 'norm4.weight'):
        assert key in state, key
    assert 'block4.0.attn.sr.weight' not in state  # sr ratio 1 in the last stage
    path = tmp_path / 'mit_b0.pth'
    torch.save({'state_dict': state}, path)
    dst = MixVisionTransformer('b0', init_cfg=dict(type='Pretrained', checkpoint=str(path)))
    assert dst.load_report['missing'] == [] and dst.load_report['unexpected'] == ['head.bias', 'head.weight']
    assert all(torch.equal(v, dst.state_dict()[k]) for k, v in src.state_dict().items())


def test_segmentor_loss_and_predict_at_input_size():
    torch.manual_seed(0)
    model = _segmentor('b0', rejection=dict(type='DepthPlaneRejection', n_points=10))
    batch = dict(img=torch.randn(2, 3, 64, 96), gt_seg=torch.randint(0, 3, (2, 64, 96)),
                 depth=torch.full((2, 64, 96), 5.0), intrinsic=torch.eye(3).repeat(2, 1, 1) * 40 + 0.0,
                 metas=[dict(sample_token='a'), dict(sample_token='b')])
    batch['intrinsic'][:, 2, 2] = 1.0
    losses = model(batch, mode='loss')
    assert set(losses) == {'loss_ce'} and torch.isfinite(losses['loss_ce'])
    losses['loss_ce'].backward()
    assert model.backbone.patch_embed1.proj.weight.grad is not None
    preds = model(batch, mode='predict')
    assert [p['sample_token'] for p in preds] == ['a', 'b']
    assert preds[0]['seg_labels'].shape == (64, 96) and preds[0]['seg_labels_rejected'].shape == (64, 96)
    assert model(batch, mode='tensor').shape == (2, 3, 64, 96)
