"""BEVMotionCorrelation: the cost volume peaks at an object's displacement, its soft-argmax recovers
it, a fresh module adds nothing, a missing previous frame adds nothing, bad settings fail; the
CenterDetHead turns the flow into velocity and supervises it."""
import pytest
import torch

from bevstack.models.temporal.motion_correlation import BEVMotionCorrelation, local_correlation
from bevstack.registry import ENCODERS


def _naive(cur, prev, d, stride):
    h, w = cur.shape[-2:]
    out = []
    for dr in range(-d, d + 1, stride):
        for dq in range(-d, d + 1, stride):
            shifted = torch.zeros_like(prev)
            r0, r1 = max(0, -dr), min(h, h - dr)
            q0, q1 = max(0, -dq), min(w, w - dq)
            shifted[:, :, r0:r1, q0:q1] = prev[:, :, r0 + dr:r1 + dr, q0 + dq:q1 + dq]
            out.append((cur * shifted).sum(1))
    return torch.stack(out, 1)


@pytest.mark.parametrize('stride', [1, 2])
def test_local_correlation_equals_the_shifted_products(stride):
    torch.manual_seed(0)
    cur, prev = torch.randn(2, 5, 9, 11), torch.randn(2, 5, 9, 11)
    expected = _naive(cur, prev, 4, stride)
    assert torch.allclose(local_correlation(cur, prev, 4, stride), expected, atol=1e-5)  # buffered (no grad)
    with_grad = local_correlation(cur.requires_grad_(), prev, 4, stride)  # the autograd path
    assert with_grad.requires_grad and torch.allclose(with_grad, expected, atol=1e-5)


def test_soft_argmax_recovers_a_moved_blob():
    """An object 4 rows (+x) and 2 columns back in the previous frame: the flow at its cell is (-4, -2)
    cells for both strides (the soft-argmax interpolates between the stride-2 displacements)."""
    torch.manual_seed(0)
    feat = torch.randn(16)
    prev, cur = torch.zeros(1, 16, 32, 32), torch.zeros(1, 16, 32, 32)
    prev[0, :, 12, 14] = feat
    cur[0, :, 16, 16] = feat
    for stride in (1, 2):
        corr = local_correlation(cur, prev, 6, stride)
        module = BEVMotionCorrelation(embed_dims=16, max_disp=6, stride=stride, temperature=0.05)
        assert torch.equal(module.displacements[corr[0, :, 16, 16].argmax()], torch.tensor([-4.0, -2.0]))
        flow = module.flow(corr.flatten(2)).view(1, 2, 32, 32)[0, :, 16, 16]
        assert torch.allclose(flow, torch.tensor([-4.0, -2.0]), atol=1e-3)


def test_fresh_module_adds_nothing_and_a_missing_frame_never_adds():
    torch.manual_seed(0)
    module = ENCODERS.build(dict(type='BEVMotionCorrelation', embed_dims=8, max_disp=2, stride=1))
    cur, prev = torch.randn(2, 8, 10, 10), torch.randn(2, 8, 10, 10)
    assert torch.count_nonzero(module(cur, prev, torch.ones(2))[0]) == 0  # zero-initialised output
    for p in module.parameters():
        torch.nn.init.normal_(p, std=0.5)
    out, flow = module(cur, prev, torch.tensor([1.0, 0.0]))
    assert out.shape == cur.shape and out[0].abs().sum() > 0 and torch.count_nonzero(out[1]) == 0
    assert flow.shape == (2, 2, 10, 10) and flow[0].abs().sum() > 0 and torch.count_nonzero(flow[1]) == 0
    out.sum().backward()
    assert module.key_proj.weight.grad.abs().sum() > 0


def test_bad_settings_and_shapes_fail_clearly():
    with pytest.raises(ValueError, match='multiple of stride'):
        BEVMotionCorrelation(embed_dims=8, max_disp=5, stride=2)
    module = BEVMotionCorrelation(embed_dims=8, max_disp=2, stride=1)
    with pytest.raises(ValueError, match=r'expected cur and prev \(B, C, H, W\)'):
        module(torch.zeros(1, 8, 4, 4), torch.zeros(1, 8, 4, 5), torch.ones(1))


def test_center_head_velocity_from_flow_adds_the_flow_velocity_and_supervises_it():
    from bevstack.models.heads.center_det_head import CenterDetHead
    torch.manual_seed(0)
    head = CenterDetHead(pc_range=(-8, -8, -1, 8, 8, 3), in_channels=8, mid_channels=8, velocity_from_flow=True,
                         flow_seconds=0.5).eval()
    bev = torch.randn(1, 8, 16, 16)  # 1 m cells
    flow = torch.zeros(1, 2, 16, 16)
    flow[0, 0] = -2.0  # every cell's content was 2 rows (-x) back 0.5 s ago: 4 m/s along +x
    temporal = dict(flow=flow, hist_valid=torch.ones(1, 1, dtype=torch.bool))
    plain = head(bev)['reg']
    out = head._outputs(bev, dict(temporal=temporal))
    assert torch.allclose(out['flow_vel'][0, 0], torch.full((16, 16), 4.0)) and out['flow_vel'][0, 1].abs().max() == 0
    assert torch.allclose(out['reg'][:, 8:], plain[:, 8:] + out['flow_vel']) and torch.equal(out['reg'][:, :8], plain[:, :8])
    box = torch.tensor([[1.5, 2.5, 0.0, 2.0, 4.0, 1.5, 0.0, 4.0, 0.0]])
    batch = dict(gt_boxes=[box], gt_labels=[torch.tensor([0])], temporal=temporal)
    assert head.train().loss(bev, batch)['loss_flow'].item() == pytest.approx(0.0, abs=1e-6)  # the flow is right
    batch['gt_boxes'] = [box.clone()]
    batch['gt_boxes'][0][0, 7] = 1.0  # a GT 3 m/s slower: L1 3 x the weight
    assert head.loss(bev, batch)['loss_flow'].item() == pytest.approx(3.0 * 0.2, rel=1e-5)
    batch['temporal'] = dict(temporal, hist_valid=torch.zeros(1, 1, dtype=torch.bool))  # no previous frame
    assert head.loss(bev, batch)['loss_flow'].item() == 0.0
    with pytest.raises(KeyError, match="batch\\['temporal'\\]\\['flow'\\]"):
        head.loss(bev, dict(gt_boxes=[box], gt_labels=[torch.tensor([0])]))


def test_residual_argument_adds_the_motion_features_to_it():
    """forward(..., residual=r) = r + forward(...) (the encoder adds the motion to the fused BEV in one product),
    a sample without a previous frame keeps r exactly."""
    torch.manual_seed(0)
    module = BEVMotionCorrelation(embed_dims=8, max_disp=2, stride=1)
    for p in module.parameters():
        torch.nn.init.normal_(p, std=0.5)
    cur, prev, residual = torch.randn(2, 8, 10, 10), torch.randn(2, 8, 10, 10), torch.randn(2, 8, 10, 10)
    valid = torch.tensor([1.0, 0.0])
    motion, flow = module(cur, prev, valid)
    summed, flow_r = module(cur, prev, valid, residual=residual)
    assert torch.allclose(summed, residual + motion, atol=1e-5) and torch.equal(flow, flow_r)
    assert torch.equal(summed[1], residual[1])
