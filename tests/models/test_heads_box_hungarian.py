"""Box code round-trip and Hungarian matching against brute force."""
import itertools
import math

import pytest
import torch

from bevstack.models.utils.box_coder import decode_boxes, encode_boxes
from bevstack.models.utils.hungarian import HungarianAssigner3D, focal_class_cost, hungarian_match
from heads_standins import random_gt


def test_box_code_round_trip_and_layout():
    boxes = random_gt(50, seed=3)['gt_boxes']
    codes = encode_boxes(boxes)
    assert codes.shape == (50, 10)
    torch.testing.assert_close(codes[:, [0, 1, 4]], boxes[:, [0, 1, 2]])
    torch.testing.assert_close(codes[:, 2].exp(), boxes[:, 3])  # log w
    torch.testing.assert_close(codes[:, 5].exp(), boxes[:, 5])  # log h
    back = decode_boxes(codes)
    torch.testing.assert_close(back[:, :6], boxes[:, :6])
    torch.testing.assert_close(back[:, 7:], boxes[:, 7:])
    # yaw comes back modulo 2*pi, wrapped to (-pi, pi]
    dyaw = torch.remainder(back[:, 6] - boxes[:, 6] + math.pi, 2 * math.pi) - math.pi
    assert dyaw.abs().max() < 1e-5
    assert (back[:, 6] <= math.pi).all() and (back[:, 6] > -math.pi - 1e-6).all()


def test_box_code_rejects_wrong_width():
    with pytest.raises(ValueError, match='last dimension of 10'):
        decode_boxes(torch.zeros(3, 9))


@pytest.mark.parametrize('nq,m,seed', [(5, 3, 0), (6, 6, 1), (3, 5, 2), (7, 1, 3)])
def test_hungarian_equals_brute_force(nq, m, seed):
    cost = torch.rand(nq, m, generator=torch.Generator().manual_seed(seed))
    rows, cols = hungarian_match(cost)
    assert len(rows) == min(nq, m) and len(set(rows.tolist())) == len(rows)
    best = math.inf
    if nq >= m:  # every GT gets a distinct prediction
        for perm in itertools.permutations(range(nq), m):
            best = min(best, sum(cost[perm[j], j].item() for j in range(m)))
    else:  # every prediction gets a distinct GT
        for perm in itertools.permutations(range(m), nq):
            best = min(best, sum(cost[i, perm[i]].item() for i in range(nq)))
    assert cost[rows, cols].sum().item() == pytest.approx(best, abs=1e-6)


def test_assigner_picks_the_obviously_right_prediction():
    gt = random_gt(3, seed=5)
    codes = torch.randn(8, 10) * 30
    logits = torch.full((8, 10), -4.0)
    truth = [6, 1, 4]  # predictions that equal the GT boxes and score their class highly
    codes[truth] = encode_boxes(gt['gt_boxes'])
    logits[truth, gt['gt_labels']] = 4.0
    pred_idx, gt_idx = HungarianAssigner3D().assign(logits, codes, gt['gt_boxes'], gt['gt_labels'],
                                                    torch.ones(10))
    assert dict(zip(gt_idx.tolist(), pred_idx.tolist())) == {0: 6, 1: 1, 2: 4}
    empty = HungarianAssigner3D().assign(logits, codes, torch.zeros(0, 9), torch.zeros(0, dtype=torch.long),
                                         torch.ones(10))
    assert empty[0].numel() == 0 and empty[1].numel() == 0


def test_gated_assigner_leaves_far_pairs_unmatched_and_prefers_near_ones():
    gt = random_gt(3, seed=5)
    codes = encode_boxes(gt['gt_boxes']).repeat(2, 1)  # queries 0-2 on the GT, 3-5 moved away
    codes[3:, 0] += torch.tensor([1.0, 10.0, 30.0])
    codes[:3, 1] += 6.0  # now only query 3 is within 4 m of a GT (1 m off GT 0)
    logits = torch.zeros(6, 10)
    logits[:3, gt['gt_labels']] = 8.0  # the far queries score the class best: the plain match takes them
    plain = HungarianAssigner3D().assign(logits, codes, gt['gt_boxes'], gt['gt_labels'], torch.ones(10))
    gated = HungarianAssigner3D(max_center_dist=4.0).assign(logits, codes, gt['gt_boxes'], gt['gt_labels'],
                                                            torch.ones(10))
    assert len(plain[0]) == 3
    assert gated[0].tolist() == [3] and gated[1].tolist() == [0]
    with pytest.raises(ValueError, match='max_center_dist'):
        HungarianAssigner3D(max_center_dist=0.0)


def test_focal_cost_orders_by_probability_and_rejects_nan():
    logits = torch.tensor([[3.0, -3.0], [-3.0, 3.0]])
    cost = focal_class_cost(logits, torch.tensor([0, 1]))
    assert cost[0, 0] < cost[1, 0] and cost[1, 1] < cost[0, 1]
    with pytest.raises(ValueError, match='NaN'):
        hungarian_match(torch.tensor([[float('nan'), 1.0]]))
