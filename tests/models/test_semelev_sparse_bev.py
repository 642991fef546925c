"""The sparse BEV path of issue 24 (PointBeV's sparse UNet and heads in pure torch): SparseBEV, the
index-gather convs, BEVUNet / heads on the active cells, CoarseFineBEVDetector(sparse_bev=True)."""
import copy

import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

import bevstack.models  # noqa: F401  (registers the components)
from bevstack.benchmarks.semelev import robot_batch
from bevstack.models.utils import sparse_conv as sp
from bevstack.models.utils.sparse_bev import SparseBEV, cell_mask
from bevstack.registry import BACKBONES, DETECTORS, HEADS


def _mask(b, h, w, p=0.3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, h, w, generator=g) < p


def _masked(dense, mask):
    return dense * mask[:, None].to(dense)


@pytest.mark.parametrize('kernel, stride, padding, dilation', [(3, 1, 1, 1), (5, 1, 2, 1), (3, 1, 2, 2), (1, 1, 0, 1),
                                                                 (3, 2, 1, 1), ((3, 1), 2, (1, 0), 1)])
def test_sparse_conv_equals_the_dense_conv_of_the_zero_filled_map_at_the_active_cells(kernel, stride, padding, dilation):
    torch.manual_seed(0)
    conv = nn.Conv2d(5, 7, kernel, stride, padding, dilation)
    dense, mask = torch.randn(2, 5, 13, 16), _mask(2, 13, 16)
    out = sp.conv2d(SparseBEV.from_dense(dense, mask), conv)
    ref = conv(_masked(dense, mask))
    if stride == 1:
        assert torch.equal(out.mask, mask)  # submanifold: the input's active set
    else:  # the output cells whose window holds an active input
        k, p = nn.modules.utils._pair(kernel), nn.modules.utils._pair(padding)
        assert torch.equal(out.mask, F.max_pool2d(mask[:, None].float(), k, stride, p)[:, 0] > 0)
    assert out.index.shape[-2:] == ref.shape[-2:]
    assert torch.allclose(out.feats, out.gather(ref), atol=1e-5)


def _mean_fill_reference(dense, mask, conv):
    """Per output cell (stride 1, a loop: the test's reference): the window of the zero-filled map with
    its inactive in-map cells set to the mean of the window's active inputs, dotted with the weight."""
    (kh, kw), (ph, pw) = conv.kernel_size, conv.padding
    b, c, h, w = dense.shape
    pad = F.pad(dense * mask[:, None], (pw, pw, ph, ph))
    act = F.pad(mask.float(), (pw, pw, ph, ph))
    inside = F.pad(torch.ones(h, w), (pw, pw, ph, ph))
    out = torch.zeros(b, conv.out_channels, h, w)
    for bi, r, col in mask.nonzero().tolist():
        rows, cols = slice(r, r + kh), slice(col, col + kw)
        win, a, ins = pad[bi, :, rows, cols], act[bi, rows, cols], inside[rows, cols]
        mean = (win * a).sum((1, 2)) / a.sum().clamp_min(1)
        win = win + mean[:, None, None] * (ins * (1 - a))
        out[bi, :, r, col] = (conv.weight * win[None]).sum((1, 2, 3)) + conv.bias
    return out


@pytest.mark.parametrize('kernel, padding', [(3, 1), (5, 2)])
def test_mean_fill_conv_reads_inactive_neighbours_as_the_window_mean(kernel, padding):
    torch.manual_seed(0)
    conv = nn.Conv2d(4, 3, kernel, 1, padding)
    dense, mask = torch.randn(2, 4, 9, 11), _mask(2, 9, 11)
    out = sp.conv2d(SparseBEV.from_dense(dense, mask, fill='mean'), conv)
    assert out.fill == 'mean' and torch.equal(out.mask, mask)
    assert torch.allclose(out.feats, out.gather(_mean_fill_reference(dense, mask, conv)), atol=1e-5)
    zero = sp.conv2d(SparseBEV.from_dense(dense, mask), conv)
    assert not torch.allclose(out.feats, zero.feats, atol=1e-3)  # the two rules differ on a partial sample


def test_mean_fill_on_a_constant_map_gives_the_dense_values_at_a_partial_sample():
    """The point of fill='mean': a sparse-trained layer sees the dense inference's input scale; on a
    constant map a partial sample reproduces the dense conv (zero padding outside the map in both) and
    the dense bilinear upsampling exactly."""
    torch.manual_seed(0)
    const = torch.randn(1, 4, 1, 1).expand(2, 4, 12, 14).contiguous()
    mask = _mask(2, 12, 14, p=0.1)
    for conv in (nn.Conv2d(4, 5, 3, 1, 1), nn.Conv2d(4, 5, 3, 2, 1)):
        out = sp.conv2d(SparseBEV.from_dense(const, mask, fill='mean'), conv)
        assert torch.allclose(out.feats, out.gather(conv(const)), atol=1e-5)
        assert not torch.allclose(sp.conv2d(SparseBEV.from_dense(const, mask), conv).feats, out.feats, atol=1e-3)
    src = const[:, :, :6, :7].contiguous()
    target = SparseBEV.structure(_mask(2, 12, 14, p=0.5, seed=1))
    src_mask = _mask(2, 6, 7, p=0.3)
    up = sp.upsample_bilinear(SparseBEV.from_dense(src, src_mask, fill='mean'), target)
    reached = target.gather(F.interpolate(src_mask[:, None].float(), size=(12, 14), mode='bilinear')[:, 0]) > 0
    ref = target.gather(F.interpolate(src, size=(12, 14), mode='bilinear'))
    assert reached.float().mean() > 0.5 and (~reached).any()
    assert torch.allclose(up.feats[reached], ref[reached], atol=1e-5)
    assert torch.equal(up.feats[~reached], torch.zeros_like(up.feats[~reached]))  # no active source: zero


def test_an_unknown_fill_is_named():
    with pytest.raises(ValueError, match="fill='nearest'"):
        SparseBEV.structure(_mask(1, 4, 4), fill='nearest')


def test_sparse_upsample_equals_interpolate_at_the_target_cells():
    for hw_in, hw_out in (((13, 15), (25, 30)), ((10, 10), (20, 20)), ((4, 7), (9, 9))):
        x = torch.randn(2, 6, *hw_in)
        src, target = _mask(2, *hw_in, p=0.6), SparseBEV.structure(_mask(2, *hw_out, p=0.4, seed=1))
        up = sp.upsample_bilinear(SparseBEV.from_dense(x, src), target)
        ref = F.interpolate(_masked(x, src), size=hw_out, mode='bilinear', align_corners=False)
        assert torch.allclose(up.feats, target.gather(ref), atol=1e-5)


def test_structure_roundtrip_and_cells_take_one_value_and_one_gradient_per_repeat():
    dense, mask = torch.randn(2, 3, 6, 7), _mask(2, 6, 7, p=0.5)
    s = SparseBEV.from_dense(dense, mask)
    assert torch.equal(s.to_dense(), _masked(dense, mask)) and s.shape == (2, 3, 6, 7)
    assert torch.equal(s.index[mask], torch.arange(int(mask.sum()))) and (s.index[~mask] == -1).all()
    cells = torch.tensor([[3, 10, 3, 41], [0, 0, 5, 6]])
    values = torch.randn(2, 4, 2, requires_grad=True)
    x = SparseBEV.from_cells(cells, values, (6, 7))
    assert torch.equal(x.mask, cell_mask(cells, (6, 7))) and len(x.coords) == 6
    assert torch.equal(x.to_dense().flatten(2)[0, :, 41], values[0, 3])
    x.feats.sum().backward()
    assert values.grad[0, :, 0].tolist() == [1, 1, 0, 1] and values.grad[1, :, 0].tolist() == [1, 0, 1, 1]


@pytest.mark.parametrize('train', [True, False])
def test_unet_on_every_cell_equals_the_dense_unet_and_their_gradients_agree(train):
    torch.manual_seed(0)
    net = BACKBONES.build(dict(type='BEVUNet', in_channels=6, channels=(8, 12, 16), out_channels=10)).train(train)
    twin = copy.deepcopy(net)
    x = torch.randn(2, 6, 25, 30, requires_grad=True)
    dense = net(x)
    sparse = twin(SparseBEV.from_dense(x, torch.ones(2, 25, 30, dtype=torch.bool)))
    assert isinstance(sparse, SparseBEV) and torch.allclose(sparse.to_dense(), dense, atol=1e-5)
    if train:  # BatchNorm running statistics updated alike
        assert torch.allclose(twin.enc2[1].running_var, net.enc2[1].running_var, atol=1e-6)
    g = torch.randn_like(dense)
    gd = torch.autograd.grad((dense * g).sum(), [x, net.enc1[0].weight, net.dec1[3].weight])
    gs = torch.autograd.grad((sparse.to_dense() * g).sum(), [x, twin.enc1[0].weight, twin.dec1[3].weight])
    for a, b in zip(gd, gs):
        assert torch.allclose(a, b, atol=1e-5 * max(1.0, a.abs().max().item()))


def test_sparse_unet_reads_nothing_outside_the_active_cells():
    torch.manual_seed(0)
    net = BACKBONES.build(dict(type='BEVUNet', in_channels=4, channels=(4, 8, 8), out_channels=4)).eval()
    x, mask = torch.randn(1, 4, 20, 20), _mask(1, 20, 20, p=0.2)
    y = net(SparseBEV.from_dense(x, mask))
    x2 = x + 5 * (~mask)[:, None]
    assert torch.equal(net(SparseBEV.from_dense(x2, mask)).feats, y.feats) and torch.equal(y.mask, mask)


HEADS_CFG = [dict(type='SemanticBEVHead', in_channels=4, mid_channels=8, class_weights=[1, 2, 1, 1, 3]),
             dict(type='ElevationBinHead', in_channels=4, mid_channels=8)]


def _gt(b, h, w):
    g = torch.Generator().manual_seed(3)
    sem = torch.randint(0, 5, (b, h, w), generator=g)
    sem[0, 0, :3] = 255
    elev = torch.rand(b, h, w, generator=g) * 7 - 3.5  # some outside the bins: clamped
    elev[1, 2, :4] = float('nan')
    return dict(gt_sem=sem, gt_elev=elev)


@pytest.mark.parametrize('cfg', HEADS_CFG)
def test_head_loss_on_every_cell_equals_the_dense_loss(cfg):
    torch.manual_seed(0)
    head = HEADS.build(cfg).train()
    twin = copy.deepcopy(head)
    bev, batch = torch.randn(2, 4, 9, 11, requires_grad=True), _gt(2, 9, 11)
    loss_mask = _mask(2, 9, 11, p=0.7)
    key = 'loss_sem' if 'Semantic' in cfg['type'] else 'loss_elev'
    dense = head.loss(bev, batch, dict(loss_mask=loss_mask))
    sparse = twin.loss(SparseBEV.from_dense(bev, torch.ones(2, 9, 11, dtype=torch.bool)), batch, dict(loss_mask=loss_mask))
    assert torch.allclose(sparse[key], dense[key], atol=1e-5)
    if key == 'loss_elev':
        assert sparse['n_clamped'] == dense['n_clamped'] > 0
    gd, = torch.autograd.grad(dense[key], bev)
    gs, = torch.autograd.grad(sparse[key], bev)
    assert torch.allclose(gs, gd, atol=1e-6)


@pytest.mark.parametrize('cfg', HEADS_CFG)
def test_sparse_head_loss_counts_the_sampled_cells_only(cfg):
    torch.manual_seed(0)
    head = HEADS.build(cfg).eval()
    bev, batch, mask = torch.randn(2, 4, 9, 11), _gt(2, 9, 11), _mask(2, 9, 11, p=0.4)
    key = 'loss_sem' if 'Semantic' in cfg['type'] else 'loss_elev'
    before = head.loss(SparseBEV.from_dense(bev, mask), batch)[key]
    (r, c), (r2, c2) = (~mask[0]).nonzero()[0].tolist(), mask[0].nonzero()[0].tolist()
    batch['gt_sem'][0, r, c], batch['gt_elev'][0, r, c] = (batch['gt_sem'][0, r, c] + 1) % 5, 2.9
    bev2 = bev.clone()
    bev2[0, :, r, c] += 3.0  # an unsampled cell's features are never read either
    assert torch.equal(head.loss(SparseBEV.from_dense(bev2, mask), batch)[key], before)
    batch['gt_sem'][0, r2, c2], batch['gt_elev'][0, r2, c2] = (batch['gt_sem'][0, r2, c2] + 1) % 5, 2.9
    assert not torch.equal(head.loss(SparseBEV.from_dense(bev, mask), batch)[key], before)
    with pytest.raises(NotImplementedError, match='dense'):
        head.predict(SparseBEV.from_dense(bev, mask), batch)


def test_a_module_without_a_sparse_rule_is_named():
    x = SparseBEV.from_dense(torch.randn(1, 2, 4, 4), _mask(1, 4, 4, p=0.5))
    with pytest.raises(NotImplementedError, match='InstanceNorm2d'):
        sp.run(nn.Sequential(nn.Conv2d(2, 2, 3, padding=1), nn.InstanceNorm2d(2)), x)
    with pytest.raises(NotImplementedError, match='groups=2'):
        sp.conv2d(x, nn.Conv2d(2, 2, 3, padding=1, groups=2))


def _detector(sparse_bev=True, mode='rnd_pillars'):
    return DETECTORS.build(dict(
        type='CoarseFineBEVDetector', sparse_bev=sparse_bev,
        img_backbone=dict(type='ResNet', depth=18, out_indices=(1, 2), frozen_stages=-1, norm_eval=False, init_cfg=None),
        img_neck=dict(type='FPN', in_channels=[128, 256], out_channels=8, num_outs=2),
        sampler=dict(type='CoarseFineSampler', bev_size=(40, 40), n_coarse=150, n_fine=120, n_anchor=5,
                     fine_patch_size=3, coarse_mode=mode),
        pulling=dict(type='SparseFeaturePulling', pc_range=(-10.0, -10.0, -0.5, 10.0, 10.0, 2.5), bev_size=(40, 40),
                     in_channels=8, out_channels=8, n_heights=2),
        bev_backbone=dict(type='BEVUNet', in_channels=8, channels=(8, 8, 16), out_channels=8),
        heads=dict(sem=dict(type='SemanticBEVHead', in_channels=8, mid_channels=8),
                   elev=dict(type='ElevationBinHead', in_channels=8, mid_channels=8))))


def _losses(model, bev, mask, batch):
    out = {}
    for name in model.head_order:
        out.update({k: v for k, v in model.heads[name].loss(bev, batch, dict(loss_mask=mask)).items() if 'loss' in k})
    return out


def test_detector_sparse_path_on_every_cell_equals_its_dense_path():
    torch.manual_seed(0)
    model = _detector().train()
    batch = robot_batch((48, 64), (40, 40))
    with torch.no_grad():
        feats = model.image_features(batch)
    cells = torch.arange(1600)[None]
    dense_bev, dense_mask = model.bev_at(feats, batch, cells, sparse=False)
    sparse_bev, sparse_mask = model.bev_at(feats, batch, cells, sparse=True)
    assert isinstance(sparse_bev, SparseBEV) and torch.equal(sparse_mask, dense_mask)
    assert torch.allclose(sparse_bev.to_dense(), dense_bev, atol=1e-5)
    dense, sparse = _losses(model, dense_bev, dense_mask, batch), _losses(model, sparse_bev, sparse_mask, batch)
    assert dense.keys() == sparse.keys() and all(torch.allclose(sparse[k], dense[k], atol=1e-5) for k in dense)
    coarse = torch.randperm(1600)[None, :150]
    assert torch.allclose(model.anchor_scores(sparse_bev, coarse), model.anchor_scores(dense_bev, coarse), atol=1e-5)


def _record_bev_inputs(model):
    seen, original = [], model.bev_backbone.forward

    def forward(x):
        seen.append(x)
        return original(x)
    model.bev_backbone.forward = forward
    return seen


def test_detector_trains_on_the_sampled_cells_and_gradients_reach_every_part():
    torch.manual_seed(0)
    model = _detector().train()
    batch = robot_batch((48, 64), (40, 40))
    seen = _record_bev_inputs(model)
    losses = model(batch, mode='loss')
    assert all(isinstance(x, SparseBEV) for x in seen) and len(seen) == 2  # the coarse and the fine pass
    assert len(seen[0].coords) == 150 and 150 < len(seen[1].coords) <= 270
    assert 0 < losses['sampled_fraction'] <= 270 / 1600
    total = losses['sem.loss_sem'] + losses['elev.loss_elev']
    total.backward()
    for part in (model.pulling, model.bev_backbone, model.heads['sem'], model.heads['elev']):
        grads = [p.grad for p in part.parameters()]
        assert all(g is not None for g in grads) and all(g.abs().sum() > 0 for g in grads)
    assert model.img_backbone.conv1.weight.grad.abs().sum() > 0  # through the pulled image features
    model.eval()  # inference: dense maps with the same weights
    pred = model(batch, mode='predict')[0]
    assert pred['sem_labels'].shape == (40, 40) and torch.isfinite(pred['elev']).all()


def test_the_dense_twin_and_dense_inference_never_take_the_sparse_path():
    model = _detector(mode='dense').train()
    batch = robot_batch((48, 64), (40, 40))
    seen = _record_bev_inputs(model)
    model(batch, mode='loss')
    model.sampler.coarse_mode = 'rnd_pillars'
    model.eval()
    model(batch, mode='predict')  # val_mode='dense'
    assert len(seen) == 2 and all(torch.is_tensor(x) and x.shape[-2:] == (40, 40) for x in seen)
