"""CenterDetHead: cell codes round-trip, local losses, peak decoding, and the motion head's context."""
import pytest
import torch

from bevstack.models.heads import CenterDetHead, GRUMotionHead
from bevstack.models.utils.centre_heatmap import centre_heatmap
from bevstack.registry import HEADS, BuildError
from heads_standins import PC_RANGE, make_targets

C = 16
GRID = (16, 20)  # 5 m x 4 m cells over PC_RANGE


def tiny_center_head(**kw):
    cfg = dict(type='CenterDetHead', pc_range=PC_RANGE, in_channels=C, mid_channels=C, num_convs=1, max_num=8)
    cfg.update(kw)
    return HEADS.build(cfg)


def perfect_maps(head, boxes, labels):
    """Heatmap logits and a regression map that encode exactly ``boxes`` at their centre cells."""
    idx, cells, code = head._cell_targets(boxes, GRID)
    reg = torch.zeros(1, 10, GRID[0] * GRID[1])
    reg[0, 7] = 1.0  # cos yaw = 1 elsewhere
    reg[0, :, cells] = code.T
    heat = centre_heatmap(boxes, labels, head.num_classes, GRID, head.bev_range)
    return torch.logit(heat.clamp(1e-4, 1 - 1e-4))[None], reg.view(1, 10, *GRID), idx


def test_cell_codes_decode_back_to_the_boxes():
    head = tiny_center_head()
    batch = make_targets([6])
    boxes = batch['gt_boxes'][0]
    _, reg, idx = perfect_maps(head, boxes, batch['gt_labels'][0])
    _, cells, _ = head._cell_targets(boxes, GRID)
    decoded = head.decode_cells(reg)[0, cells]
    assert idx.numel() == 6
    assert torch.allclose(decoded[:, :6], boxes[idx, :6], atol=1e-4)
    assert torch.allclose(decoded[:, 7:], boxes[idx, 7:], atol=1e-5)
    assert torch.allclose(torch.atan2((decoded[:, 6] - boxes[idx, 6]).sin(), (decoded[:, 6] - boxes[idx, 6]).cos()),
                          torch.zeros(6), atol=1e-5)


def test_predict_returns_the_encoded_boxes_with_their_classes():
    head = tiny_center_head(max_num=5).eval()
    boxes = torch.tensor([[12.0, -9.0, 0.5, 2.0, 4.5, 1.6, 0.3, 1.0, -2.0],
                          [-22.0, 14.0, 0.4, 0.7, 0.7, 1.7, -1.0, 0.0, 0.5]])
    labels = torch.tensor([0, 5])
    heat, reg, _ = perfect_maps(head, boxes, labels)
    head.forward = lambda bev: dict(heat_logits=heat, reg=reg, attr_logits=None, feats=bev)
    context = {}
    res = head.predict(torch.zeros(1, C, *GRID), None, context)[0]
    top = res['scores'].argsort(descending=True)[:2]
    assert sorted(res['labels'][top].tolist()) == [0, 5]
    order = res['labels'][top].argsort()
    assert torch.allclose(res['boxes'][top][order], boxes, atol=1e-4)
    assert res['scores'].numel() == 5 and (res['scores'][top] > 0.99).all()
    assert res['attrs'][top][order].tolist() == [head.default_attr[0].item(), head.default_attr[5].item()]
    assert context['det.boxes'].shape == (1, GRID[0] * GRID[1], 9) and len(context['det.keep'][0]) == 5


def test_losses_are_local_finite_and_reach_every_parameter():
    torch.manual_seed(0)
    head = tiny_center_head()
    bev = torch.randn(2, C, *GRID, requires_grad=True)
    batch = make_targets([5, 0])
    batch['gt_boxes'][0][0, 7:] = float('nan')  # a GT without velocity
    context = {}
    losses = head.loss(bev, batch, context)
    assert set(losses) == {'loss_heatmap', 'loss_bbox', 'loss_attr'}
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    missing = [n for n, p in head.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f'no gradient reached {missing}'
    assert [len(c) for c, _ in context['det.assign']] == [5, 0]
    assert context['det.queries'].shape == (2, GRID[0] * GRID[1], C)


def test_training_on_one_frame_finds_the_objects():
    torch.manual_seed(0)
    head = tiny_center_head(max_num=3)
    batch = make_targets([3], seed=1)
    bev = torch.randn(1, C, *GRID)
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    for _ in range(80):
        loss = sum(head.loss(bev, batch).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
    head.eval()
    res = head.predict(bev)[0]
    gt = batch['gt_boxes'][0]
    dist = torch.cdist(res['boxes'][:, :2], gt[:, :2])  # (3 predictions, 3 GT)
    assert dist.min(0).values.max() < 1.0  # every object found within 1 m (cells are 5 x 4 m)
    best = dist.argmin(0)
    assert res['labels'][best].tolist() == batch['gt_labels'][0].tolist()


def test_motion_head_reads_the_centre_cells():
    torch.manual_seed(0)
    det, motion = tiny_center_head(), GRUMotionHead(PC_RANGE, query_dims=C, bev_channels=C, hidden_dims=16,
                                                    num_modes=2, fut_steps=12)
    bev = torch.randn(2, C, *GRID)
    batch = make_targets([4, 2])
    context = {}
    det.loss(bev, batch, context)
    losses = motion.loss(bev, batch, context)
    assert set(losses) == {'loss_reg', 'loss_cls'} and all(torch.isfinite(v) for v in losses.values())
    det.eval()
    context = {}
    det.predict(bev, batch, context)
    out = motion.predict(bev, batch, context)
    assert [o['trajs'].shape for o in out] == [(8, 2, 12, 2)] * 2


def test_bad_config_is_a_clear_error():
    with pytest.raises(BuildError, match='code_weights'):
        tiny_center_head(code_weights=(1.0,) * 9)
    with pytest.raises(BuildError, match='nms_kernel'):
        tiny_center_head(nms_kernel=2)
