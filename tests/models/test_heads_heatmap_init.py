"""HeatmapQueryInit: centre-heatmap targets, peak-to-query selection, and its use in QuantifyDetHead."""
import torch

from bevstack.models.heads.heatmap_query_init import HeatmapQueryInit
from bevstack.models.utils.centre_heatmap import (centre_heatmap, gaussian_focal_loss,
                                                   gaussian_radius)
from bevstack.registry import HEADS
from heads_standins import PC_RANGE, TEST_ATTN, make_targets

C = 16
BEV_RANGE = (PC_RANGE[0], PC_RANGE[1], PC_RANGE[3], PC_RANGE[4])  # 80 m x 80 m


def test_centre_heatmap_peaks_at_the_box_cell_of_its_class():
    # 40 x 20 grid over 80 m x 80 m: cells of 2 m (x, rows) by 4 m (y, cols)
    boxes = torch.tensor([[11.0, -13.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0],
                          [-30.0, 30.0, 0.0, 0.5, 0.5, 1.0, 0.0, 0.0, 0.0],
                          [100.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]])  # the last is off the grid
    heat = centre_heatmap(boxes, torch.tensor([3, 7, 1]), 10, (40, 20), BEV_RANGE, min_radius=2)
    assert heat.shape == (10, 40, 20)
    row, col = int((11 + 40) // 2), int((-13 + 40) // 4)  # rows follow +x, cols +y
    assert heat[3, row, col] == 1.0 and heat[3].argmax() == row * 20 + col
    assert heat[7, (-30 + 40) // 2, (30 + 40) // 4] == 1.0
    assert heat.eq(1).sum() == 2 and heat[1].sum() == 0  # off-grid boxes draw nothing
    assert 0 < heat[3, row + 1, col] < 1 and heat[3, row + 3, col] == 0  # cut at radius 2
    assert heat[[0, 2, 4, 5, 6, 8, 9]].sum() == 0


def test_gaussian_radius_grows_with_the_box_and_shrinks_with_the_overlap():
    small, large = gaussian_radius(torch.tensor([2.0, 8.0]), torch.tensor([1.0, 4.0]))
    assert 0 < small < large
    strict = gaussian_radius(torch.tensor([8.0]), torch.tensor([4.0]), min_overlap=0.7)
    assert strict < large


def test_gaussian_focal_loss_is_lowest_for_the_target_itself():
    target = centre_heatmap(torch.tensor([[0.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]]),
                            torch.tensor([0]), 2, (40, 40), BEV_RANGE)
    logit_of_target = torch.logit(target.clamp(1e-3, 1 - 1e-3))
    shifted = torch.roll(logit_of_target, shifts=5, dims=1)
    assert gaussian_focal_loss(logit_of_target, target) < gaussian_focal_loss(shifted, target)
    assert gaussian_focal_loss(torch.full_like(target, -3.0), target) > gaussian_focal_loss(logit_of_target, target)


def test_queries_sit_on_the_strongest_peaks_and_carry_their_bev_feature():
    torch.manual_seed(0)
    init = HeatmapQueryInit(C, num_classes=3, num_query=2, pc_range=PC_RANGE)
    bev = torch.zeros(1, C, 10, 8)
    bev[0, 0, 2, 5] = 5.0  # two bright cells in channel 0
    bev[0, 0, 7, 1] = 3.0
    with torch.no_grad():  # heatmap logits of class 1 = channel 0 (identity conv), others very low
        init.heatmap[0].weight.zero_()
        init.heatmap[0].weight[:, :, 1, 1] = torch.eye(C)
        init.heatmap[1].eval()
        init.heatmap[-1].weight.zero_()
        init.heatmap[-1].weight[1, 0] = 1.0
        init.heatmap[-1].bias.copy_(torch.tensor([-9.0, -2.0, -9.0]))
    init.eval()
    out = init(bev)
    assert out['peak_labels'].tolist() == [[1, 1]]
    expected_ref = torch.tensor([[(2 + 0.5) / 10, (5 + 0.5) / 8], [(7 + 0.5) / 10, (1 + 0.5) / 8]])
    assert torch.allclose(out['ref'][0, :, :2], expected_ref)
    assert out['peak_scores'][0, 0] > out['peak_scores'][0, 1]
    onehot = torch.nn.functional.one_hot(torch.tensor([1, 1]), 3).float()
    expected_query = bev[0, :, [2, 7], [5, 1]].T + init.class_embed(onehot)
    assert torch.allclose(out['query'][0], expected_query, atol=1e-6)


def test_heatmap_learns_where_the_objects_are():
    torch.manual_seed(0)
    init = HeatmapQueryInit(C, num_classes=2, num_query=3, pc_range=PC_RANGE)
    gt = [torch.tensor([[10.0, -20.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]])]
    labels = [torch.tensor([1])]
    bev = torch.randn(1, C, 16, 16)
    row, col = int((10 + 40) // 5), int((-20 + 40) // 5)  # 5 m cells
    bev[0, :, row, col] += 3.0  # the object's cell looks different
    opt = torch.optim.Adam(init.parameters(), lr=1e-2)
    for _ in range(60):
        loss = init.loss(init(bev)['heat_logits'], gt, labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
    init.eval()
    out = init(bev)
    assert out['peak_labels'][0, 0] == 1
    assert torch.allclose(out['ref'][0, 0, :2], torch.tensor([(row + 0.5) / 16, (col + 0.5) / 16]))


def test_det_head_with_heatmap_init_trains_and_scores_with_the_peaks():
    torch.manual_seed(0)
    head = HEADS.build(dict(type='QuantifyDetHead', pc_range=PC_RANGE, embed_dims=C, num_query=12,
                            num_layers=2, num_heads=4, ffn_dims=32, num_points=2, dropout=0.0,
                            self_attn=TEST_ATTN, max_num=10, query_init=dict(type='HeatmapQueryInit')))
    assert not hasattr(head, 'query_embedding')  # the queries come from the heatmap only
    bev = torch.randn(2, C, 16, 16, requires_grad=True)
    context = {}
    losses = head.loss(bev, make_targets([4, 2]), context)
    assert {'loss_heatmap', 'loss_cls', 'loss_bbox', 'd0.loss_cls'} <= set(losses)
    sum(losses.values()).backward()
    assert head.query_init.heatmap[0].weight.grad.abs().sum() > 0 and bev.grad.abs().sum() > 0
    assert [len(p) for p, _ in context['det.assign']] == [4, 2]
    head.eval()
    context = {}
    results = head.predict(bev.detach(), None, context=context)
    out = head(bev.detach())
    bound = out['init']['peak_scores'].max()
    assert all(r['scores'].numel() == 10 and (r['scores'] <= bound + 1e-6).all() for r in results)
    peak_labels = out['init']['peak_labels'].gather(1, context['det.index'])  # each box keeps its peak's class
    assert all(torch.equal(r['labels'], peak_labels[i, :len(r['labels'])]) for i, r in enumerate(results))
