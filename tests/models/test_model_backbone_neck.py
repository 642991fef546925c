"""ResNet (torchvision names, pretrained loading, freezing) and FPN."""
import pytest
import torch

import bevstack.models  # noqa: F401
from bevstack.registry import BACKBONES, NECKS

# torchvision's published parameter counts (docs "Classification" table) minus the fc layer
TORCHVISION_PARAMS_NO_FC = {18: 11_689_512 - 513_000, 34: 21_797_672 - 513_000,
                            50: 25_557_032 - 2_049_000, 101: 44_549_160 - 2_049_000}


def torchvision_resnet18_state_dict(seed: int = 0) -> dict:
    """A state dict laid out as torchvision's resnet18 (written from its naming scheme)."""
    gen = torch.Generator().manual_seed(seed)
    state = {}

    def conv(name, c_out, c_in, k):
        state[f'{name}.weight'] = torch.randn(c_out, c_in, k, k, generator=gen)

    def bn(name, c):
        state.update({f'{name}.weight': torch.rand(c, generator=gen) + 0.5,
                      f'{name}.bias': torch.randn(c, generator=gen),
                      f'{name}.running_mean': torch.randn(c, generator=gen),
                      f'{name}.running_var': torch.rand(c, generator=gen) + 0.5,
                      f'{name}.num_batches_tracked': torch.tensor(7)})

    conv('conv1', 64, 3, 7)
    bn('bn1', 64)
    c_in = 64
    for stage, planes in enumerate((64, 128, 256, 512), start=1):
        for block in range(2):
            pre = f'layer{stage}.{block}'
            conv(f'{pre}.conv1', planes, c_in if block == 0 else planes, 3)
            bn(f'{pre}.bn1', planes)
            conv(f'{pre}.conv2', planes, planes, 3)
            bn(f'{pre}.bn2', planes)
            if block == 0 and stage > 1:
                conv(f'{pre}.downsample.0', planes, c_in, 1)
                bn(f'{pre}.downsample.1', planes)
        c_in = planes
    state['fc.weight'] = torch.randn(1000, 512, generator=gen)
    state['fc.bias'] = torch.randn(1000, generator=gen)
    return state


def test_reference_state_dict_is_torchvision_sized():
    state = torchvision_resnet18_state_dict()
    assert len(state) == 122  # len(torchvision.models.resnet18().state_dict())
    n_params = sum(v.numel() for k, v in state.items() if 'running' not in k and 'tracked' not in k)
    assert n_params == 11_689_512


@pytest.mark.parametrize('depth', [18, 34, 50, 101])
def test_parameter_counts_match_torchvision(depth):
    net = BACKBONES.build(dict(type='ResNet', depth=depth))
    assert sum(p.numel() for p in net.parameters()) == TORCHVISION_PARAMS_NO_FC[depth]


@pytest.mark.parametrize('depth,channels', [(18, [64, 128, 256, 512]),
                                            (50, [256, 512, 1024, 2048])])
def test_resnet_output_shapes(depth, channels):
    net = BACKBONES.build(dict(type='ResNet', depth=depth, out_indices=(0, 1, 2, 3)))
    outs = net(torch.randn(2, 3, 64, 96))
    assert net.out_channels == channels
    assert [o.shape for o in outs] == [(2, c, 64 // s, 96 // s)
                                       for c, s in zip(channels, (4, 8, 16, 32))]


@pytest.mark.parametrize('nested', [None, 'state_dict', 'model'])
def test_torchvision_checkpoint_loads(tmp_path, nested, caplog):
    state = torchvision_resnet18_state_dict()
    path = tmp_path / 'resnet18_tv.pth'
    torch.save(state if nested is None else {nested: state, 'meta': {'epoch': 3}}, path)
    with caplog.at_level('INFO', logger='bevstack.models.utils.pretrained'):
        net = BACKBONES.build(dict(type='ResNet', depth=18,
                                   init_cfg=dict(type='Pretrained', checkpoint=str(path))))
    assert 'resnet18_tv.pth' in caplog.text and "unexpected: ['fc.bias', 'fc.weight']" in caplog.text
    report = net.load_report
    assert report['missing'] == [] and report['shape_mismatch'] == []
    assert report['unexpected'] == ['fc.bias', 'fc.weight']
    own = net.state_dict()
    for key in ('conv1.weight', 'layer3.0.downsample.1.running_var', 'layer4.1.conv2.weight'):
        torch.testing.assert_close(own[key], state[key])


def test_checkpoint_problems_are_reported_or_clear_errors(tmp_path):
    state = torchvision_resnet18_state_dict()
    state['conv1.weight'] = torch.randn(64, 4, 7, 7)  # a 4-channel stem
    del state['layer1.0.bn1.running_mean']
    path = tmp_path / 'odd.pth'
    torch.save(state, path)
    net = BACKBONES.build(dict(type='ResNet', depth=18,
                               init_cfg=dict(type='Pretrained', checkpoint=str(path))))
    assert net.load_report['missing'] == ['layer1.0.bn1.running_mean']  # absent from the file
    assert net.load_report['shape_mismatch'] == [
        'conv1.weight: checkpoint (64, 4, 7, 7) vs model (64, 3, 7, 7)']

    text = tmp_path / 'notes.txt'
    text.write_text('not a checkpoint')
    with pytest.raises(Exception, match='notes.txt'):
        BACKBONES.build(dict(type='ResNet', depth=18,
                             init_cfg=dict(type='Pretrained', checkpoint=str(text))))
    with pytest.raises(Exception, match='missing.pth'):
        BACKBONES.build(dict(type='ResNet', depth=18, init_cfg=dict(
            type='Pretrained', checkpoint=str(tmp_path / 'missing.pth'))))
    torch.save({'epochs': 3, 'lr': 0.1}, tmp_path / 'hparams.pth')
    with pytest.raises(Exception, match='hparams.pth.*non-tensor'):
        BACKBONES.build(dict(type='ResNet', depth=18, init_cfg=dict(
            type='Pretrained', checkpoint=str(tmp_path / 'hparams.pth'))))


class _NotData:
    """An object that only unpickles by running code: weights_only must refuse it."""


def test_checkpoint_with_code_is_refused(tmp_path):
    path = tmp_path / 'code.pth'
    torch.save({'conv1.weight': _NotData()}, path)
    with pytest.raises(Exception, match='code.pth.*weights_only'):
        BACKBONES.build(dict(type='ResNet', depth=18,
                             init_cfg=dict(type='Pretrained', checkpoint=str(path))))


def test_frozen_stages_and_norm_eval():
    net = BACKBONES.build(dict(type='ResNet', depth=18, frozen_stages=1, norm_eval=True))
    net.train()
    assert not any(p.requires_grad for p in net.conv1.parameters())
    assert not any(p.requires_grad for p in net.layer1.parameters())
    assert all(p.requires_grad for p in net.layer2.parameters())
    assert not any(m.training for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d))
    before = net.layer2[0].bn1.running_mean.clone()
    net(torch.randn(2, 3, 32, 32))
    torch.testing.assert_close(net.layer2[0].bn1.running_mean, before)  # statistics frozen


def test_resnet_gradients_reach_trainable_parameters():
    net = BACKBONES.build(dict(type='ResNet', depth=18, frozen_stages=0))
    sum(o.mean() for o in net(torch.randn(2, 3, 32, 32))).backward()
    for name, param in net.named_parameters():
        if param.requires_grad:
            assert param.grad is not None and param.grad.abs().sum() > 0, name
        else:
            assert param.grad is None, name


@pytest.mark.parametrize('extra', ['on_output', 'on_input', False])
def test_fpn_shapes_and_gradients(extra):
    fpn = NECKS.build(dict(type='FPN', in_channels=[8, 16, 32], out_channels=12, num_outs=4,
                           add_extra_convs=extra))
    feats = [torch.randn(2, 8, 16, 24), torch.randn(2, 16, 8, 12), torch.randn(2, 32, 4, 6)]
    outs = fpn(feats)
    assert [o.shape for o in outs] == [(2, 12, 16, 24), (2, 12, 8, 12), (2, 12, 4, 6),
                                       (2, 12, 2, 3)]
    sum(o.square().mean() for o in outs).backward()
    for name, param in fpn.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name


def test_fpn_top_down_reaches_fine_levels():
    """The finest output depends on the coarsest input (the top-down path), not vice versa."""
    torch.manual_seed(0)
    fpn = NECKS.build(dict(type='FPN', in_channels=[4, 8], out_channels=6, num_outs=2))
    fine, coarse = torch.randn(1, 4, 8, 8), torch.randn(1, 8, 4, 4)
    out_a = fpn([fine, coarse])
    out_b = fpn([fine, coarse + 1.0])
    assert not torch.allclose(out_a[0], out_b[0])
    out_c = fpn([fine + 1.0, coarse])
    torch.testing.assert_close(out_c[1], out_a[1])
