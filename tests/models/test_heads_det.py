"""QuantifyDetHead and its decoder: shapes, gradients, matching-driven losses, NMS-free decoding."""
import pytest
import torch

from bevstack.constants import ATTRIBUTES, DETECTION_CLASSES
from bevstack.models.heads import BEVDeformableCrossAttention
from bevstack.models.heads.det_head import attribute_mask
from bevstack.registry import HEADS, BuildError
from heads_standins import PC_RANGE, TEST_ATTN, make_targets

C = 32


def tiny_det_head(**kw):
    cfg = dict(type='QuantifyDetHead', pc_range=PC_RANGE, embed_dims=C, num_query=20, num_layers=2,
               num_heads=4, ffn_dims=64, num_points=2, dropout=0.0, self_attn=TEST_ATTN, max_num=15)
    cfg.update(kw)
    return HEADS.build(cfg)


def test_forward_shapes():
    torch.manual_seed(0)
    head = tiny_det_head()
    out = head(torch.randn(2, C, 16, 12))
    assert len(out['cls_scores']) == len(out['bbox_preds']) == 2
    assert out['cls_scores'][-1].shape == (2, 20, 10)
    assert out['bbox_preds'][-1].shape == (2, 20, 10)
    assert out['queries'].shape == (2, 20, C) and out['attr_logits'].shape == (2, 20, len(ATTRIBUTES))
    centers = out['bbox_preds'][-1][..., [0, 1, 4]]  # sigmoid refinement keeps centres inside pc_range
    lo, hi = torch.tensor(PC_RANGE[:3]), torch.tensor(PC_RANGE[3:])
    assert ((centers >= lo) & (centers <= hi)).all()


def test_loss_names_and_gradients_reach_every_parameter():
    torch.manual_seed(0)
    head = tiny_det_head()
    bev = torch.randn(2, C, 16, 16, requires_grad=True)
    batch = make_targets([5, 3])
    context = {}
    losses = head.loss(bev, batch, context)
    assert set(losses) == {'loss_cls', 'loss_bbox', 'd0.loss_cls', 'd0.loss_bbox', 'loss_attr'}
    assert all(v.ndim == 0 and torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    missing = [n for n, p in head.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f'no gradient reached {missing}'
    assert bev.grad.abs().sum() > 0
    assert context['det.queries'].shape == (2, 20, C) and context['det.boxes'].shape == (2, 20, 9)
    assert [len(p) for p, _ in context['det.assign']] == [5, 3]


def test_empty_gt_and_nan_velocity_give_finite_losses():
    torch.manual_seed(0)
    head = tiny_det_head()
    batch = make_targets([0, 2])
    batch['gt_boxes'][1][0, 7:] = float('nan')  # nuScenes boxes without a velocity estimate
    losses = head.loss(torch.randn(2, C, 8, 8), batch)
    assert all(torch.isfinite(v) for v in losses.values())


def test_training_on_one_scene_lowers_the_loss():
    torch.manual_seed(0)
    head = tiny_det_head()
    bev = torch.randn(1, C, 8, 8)
    batch = make_targets([4], seed=7)
    opt = torch.optim.AdamW(head.parameters(), lr=2e-3)
    first = None
    for _ in range(40):
        loss = sum(v for k, v in head.loss(bev, batch).items())
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.6 * first


def test_predict_matches_the_contract():
    torch.manual_seed(0)
    head = tiny_det_head()
    context = {}
    res = head.predict(torch.randn(2, C, 8, 8), None, context)
    assert len(res) == 2
    for r, keep in zip(res, context['det.keep']):
        k = r['boxes'].shape[0]
        assert k == 15 and r['boxes'].shape == (k, 9) and r['boxes'].dtype == torch.float32
        assert r['scores'].shape == (k,) and r['labels'].dtype == torch.int64 and r['attrs'].shape == (k,)
        assert (r['scores'][:-1] >= r['scores'][1:]).all()  # top-k: sorted
        assert (r['boxes'][:, 3:6] > 0).all() and keep.shape == (k,)
        allowed = attribute_mask()[r['labels']]
        ok = torch.where(r['attrs'] >= 0, allowed.gather(1, r['attrs'].clamp(min=0)[:, None])[:, 0],
                         ~allowed.any(1))
        assert ok.all(), 'every attribute must belong to its class (and -1 for cones/barriers)'


def test_attribute_mask_and_class_defaults():
    mask = attribute_mask()
    ped, cone, car = (DETECTION_CLASSES.index(n) for n in ('pedestrian', 'traffic_cone', 'car'))
    assert mask[ped].sum() == 3 and not mask[cone].any() and mask[car].sum() == 3
    head = tiny_det_head(with_attr=False)
    res = head.predict(torch.randn(1, C, 8, 8))[0]
    expected = head.default_attr[res['labels']]
    assert torch.equal(res['attrs'], expected)


def test_deformable_cross_attention_equals_bilinear_reference():
    """With weights fixed, the module's output is the mean of bilinear samples at ref + offsets."""
    torch.manual_seed(0)
    attn = BEVDeformableCrossAttention(embed_dims=8, num_heads=2, num_points=3, dropout=0.0)
    for lin in (attn.value_proj, attn.output_proj):
        torch.nn.init.eye_(lin.weight)
        torch.nn.init.zeros_(lin.bias)
    h, w = 6, 10
    bev = torch.randn(1, 8, h, w)
    ref = torch.rand(1, 4, 2)  # (x, y) in [0, 1]
    out = attn(torch.randn(1, 4, 8), ref, bev)
    offsets = attn.sampling_offsets.bias.view(2, 3, 2)  # (heads, points, (dx, dy)) in cells
    expected = torch.zeros(4, 8)
    for q in range(4):
        for head in range(2):
            for p in range(3):
                # row coordinate (x) and col coordinate (y) in pixels, align_corners=False
                r = (ref[0, q, 0] + offsets[head, p, 0] / h) * h - 0.5
                c = (ref[0, q, 1] + offsets[head, p, 1] / w) * w - 0.5
                feat = torch.zeros(4)
                r0, c0 = int(torch.floor(r)), int(torch.floor(c))
                for rr, cc in ((r0, c0), (r0 + 1, c0), (r0, c0 + 1), (r0 + 1, c0 + 1)):
                    wt = (1 - abs(r - rr)) * (1 - abs(c - cc))
                    if 0 <= rr < h and 0 <= cc < w:
                        feat += wt * bev[0, head * 4:(head + 1) * 4, rr, cc]
                expected[q, head * 4:(head + 1) * 4] += feat / 3  # zero-init weights: uniform softmax
    torch.testing.assert_close(out[0], expected, atol=1e-5, rtol=1e-4)


def test_bad_config_is_a_clear_error():
    with pytest.raises(BuildError, match='pc_range'):
        tiny_det_head(pc_range=(0, 1, 2))
    with pytest.raises(KeyError, match='gt_boxes'):
        tiny_det_head().loss(torch.randn(1, C, 4, 4), {})
