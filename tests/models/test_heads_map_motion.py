"""BEVMapSegHead and GRUMotionHead: shapes, geometry of the map resampling, losses, gradients."""
import pytest
import torch

import bevstack.models.heads  # noqa: F401  (registers the heads)
from bevstack.models.heads.bev_sampling import sample_bev
from bevstack.registry import HEADS, BuildError
from heads_standins import PC_RANGE, make_targets

C = 16


def tiny_map_head(**kw):
    cfg = dict(type='BEVMapSegHead', pc_range=PC_RANGE, in_channels=C, mid_channels=16,
               map_range=(-30.0, -15.0, 30.0, 15.0), map_size=(40, 20), num_upsample=2)
    cfg.update(kw)
    return HEADS.build(cfg)


def tiny_motion_head(**kw):
    cfg = dict(type='GRUMotionHead', pc_range=PC_RANGE, query_dims=8, bev_channels=C, hidden_dims=16,
               num_modes=3, fut_steps=12)
    cfg.update(kw)
    return HEADS.build(cfg)


def test_sample_bev_follows_the_raster_convention():
    """Row i <-> x, col j <-> y: a feature equal to the cell's x (row) and y (col) reads back ego xy."""
    h, w = 20, 10
    rng = (-40.0, -40.0, 40.0, 40.0)
    xs = -40 + (torch.arange(h) + 0.5) * 80 / h
    ys = -40 + (torch.arange(w) + 0.5) * 80 / w
    bev = torch.stack([xs[:, None].expand(h, w), ys[None, :].expand(h, w)])[None]  # (1, 2, H, W)
    pts = torch.tensor([[[10.0, -20.0], [-30.0, 4.0], [0.0, 0.0]]])
    torch.testing.assert_close(sample_bev(bev, pts, rng), pts)
    assert sample_bev(bev, torch.tensor([[[100.0, 0.0]]]), rng).abs().sum() == 0  # outside: zeros


def test_map_head_shapes_probs_and_gradients():
    torch.manual_seed(0)
    head = tiny_map_head()
    bev = torch.randn(2, C, 16, 16, requires_grad=True)
    gt = (torch.rand(2, 3, 40, 20) > 0.8).to(torch.uint8)
    losses = head.loss(bev, dict(gt_map=gt))
    assert set(losses) == {'loss_bce', 'loss_dice'}
    sum(losses.values()).backward()
    missing = [n for n, p in head.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f'no gradient reached {missing}'
    probs = head.predict(bev)
    assert len(probs) == 2 and probs[0]['map_probs'].shape == (3, 40, 20)
    assert probs[0]['map_probs'].dtype == torch.float32
    assert probs[0]['map_probs'].min() >= 0 and probs[0]['map_probs'].max() <= 1


def test_map_head_reads_only_the_map_range():
    """The map covers x +-30, y +-15 of an 80 m BEV: features outside that window must not matter."""
    torch.manual_seed(0)
    head = tiny_map_head().eval()
    bev = torch.randn(1, C, 16, 16)  # 5 m cells: the map window is rows 2..13, cols 5..10
    changed = bev.clone()
    changed[:, :, :1] += 5.0  # rows of x < -35 m
    changed[:, :, :, :3] -= 5.0  # cols of y < -25 m
    torch.testing.assert_close(head(bev), head(changed))
    inside = bev.clone()
    inside[:, :, 8, 8] += 5.0
    assert not torch.allclose(head(bev), head(inside))


def test_map_head_rejects_a_mismatched_target():
    with pytest.raises(ValueError, match='map_size'):
        tiny_map_head().loss(torch.randn(1, C, 8, 8), dict(gt_map=torch.zeros(1, 3, 400, 200)))
    with pytest.raises(BuildError, match='divisible'):
        tiny_map_head(map_size=(42, 20))


def _det_context(counts, nq=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = len(counts)
    boxes = torch.cat([(torch.rand(b, nq, 2, generator=g) - 0.5) * 60, torch.rand(b, nq, 7, generator=g)], -1)
    assign = [(torch.randperm(nq, generator=g)[:n], torch.arange(n)) for n in counts]
    return {'det.queries': torch.randn(b, nq, 8, generator=g, requires_grad=True), 'det.boxes': boxes,
            'det.assign': assign, 'det.keep': [torch.tensor([0, 3, 3]), torch.tensor([5])][:b]}


def test_motion_shapes_losses_and_gradients():
    torch.manual_seed(0)
    head = tiny_motion_head()
    bev = torch.randn(2, C, 8, 8, requires_grad=True)
    ctx = _det_context([4, 2])
    losses = head.loss(bev, make_targets([4, 2]), ctx)
    assert set(losses) == {'loss_reg', 'loss_cls'} and all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    missing = [n for n, p in head.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f'no gradient reached {missing}'
    assert ctx['det.queries'].grad.abs().sum() > 0 and bev.grad.abs().sum() > 0  # F_det and F_map
    out = head.predict(bev, None, ctx)
    assert out[0]['trajs'].shape == (3, 3, 12, 2) and out[1]['trajs'].shape == (1, 3, 12, 2)
    torch.testing.assert_close(out[0]['traj_scores'].sum(-1), torch.ones(3))


def test_motion_winner_takes_all_trains_only_the_best_mode():
    torch.manual_seed(0)
    head = tiny_motion_head()
    y = torch.randn(5, 8 + C)
    trajs, logits = head(y)
    gt = trajs.detach()[:, 1] + 0.01  # mode 1 is the nearest for every agent
    mask = torch.ones(5, 12)
    mask[0, 6:] = 0
    losses = head.wta_loss(trajs, logits, gt, mask)
    assert losses['loss_reg'].item() == pytest.approx(0.02 * head.loss_reg_weight, rel=1e-4)
    grad = torch.autograd.grad(losses['loss_reg'], trajs)[0]
    assert grad[:, 1].abs().sum() > 0 and grad[:, [0, 2]].abs().sum() == 0
    assert grad[0, 1, 6:].abs().sum() == 0  # masked steps carry no loss
    nan_gt = gt.clone()
    nan_gt[0, 6:] = float('nan')  # unknown steps may hold NaN: same loss as masking them
    torch.testing.assert_close(head.wta_loss(trajs, logits, nan_gt, mask)['loss_reg'], losses['loss_reg'])
    expected_cls = torch.nn.functional.cross_entropy(logits, torch.ones(5, dtype=torch.long))
    assert losses['loss_cls'].item() == pytest.approx(head.loss_cls_weight * expected_cls.item(), rel=1e-5)


def test_motion_without_agents_or_det_context():
    head = tiny_motion_head()
    ctx = _det_context([0, 0])
    losses = head.loss(torch.randn(2, C, 8, 8), make_targets([0, 0]), ctx)
    assert all(v.item() == 0 for v in losses.values())
    with pytest.raises(KeyError, match='heads.det'):
        head.loss(torch.randn(1, C, 8, 8), make_targets([1]), {})
    with pytest.raises(ValueError, match='fut_steps'):
        tiny_motion_head(fut_steps=6).loss(torch.randn(2, C, 8, 8), make_targets([2, 1]), _det_context([2, 1]))


def test_motion_rollout_per_agent_or_per_mode_and_its_step_hook():
    torch.manual_seed(0)
    head = tiny_motion_head()
    x = head.input_proj(torch.randn(4, 8 + C))
    trajs, logits = head.rollout(x)
    per_mode = head.rollout(x[:, None].expand(-1, 3, -1))  # one summary per mode: the same cascade
    torch.testing.assert_close(per_mode[0], trajs)
    torch.testing.assert_close(per_mode[1], logits)
    seen = []

    def hook(t, inp, pos):
        seen.append(pos.clone())
        return inp

    hooked = head.rollout(x, step_hook=hook)
    assert torch.equal(hooked[0], trajs) and torch.equal(hooked[1], logits) and len(seen) == 12
    assert not seen[0].any() and all(torch.equal(seen[t + 1], trajs[:, :, t]) for t in range(11))  # reached so far

    def push_mode0(t, inp, pos):  # (A*K, D) rows are agent-major: mode 0 is every K-th row
        inp = inp.clone()
        inp[::3] += 1.0
        return inp

    pushed, _ = head.rollout(x, step_hook=push_mode0)
    assert not torch.allclose(pushed[:, 0], trajs[:, 0]) and torch.equal(pushed[:, 1:], trajs[:, 1:])
