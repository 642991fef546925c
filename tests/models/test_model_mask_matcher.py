"""MaskHungarianMatcher equals brute force over every injective assignment (Q <= 6, G <= 4)."""
import itertools

import pytest
import torch
import torch.nn.functional as F

from bevstack.models.utils import MaskHungarianMatcher


def _pair_cost(m, cls_logits, mask_logits, attrs, gt_labels, gt_masks, gt_attrs, q, g):
    """The composite cost of one (query, GT) pair, written out directly."""
    p = cls_logits[q].softmax(-1)[gt_labels[g]]
    bce = F.binary_cross_entropy_with_logits(mask_logits[q], gt_masks[g].float())
    s, t = mask_logits[q].sigmoid().flatten(), gt_masks[g].float().flatten()
    dice = 1 - (2 * (s * t).sum() + 1) / (s.sum() + t.sum() + 1)
    l1 = (attrs[q] - gt_attrs[g]).abs().mean()
    return -m.cls_weight * p + m.mask_weight * bce + m.dice_weight * dice + m.reg_weight * l1


@pytest.mark.parametrize('q,g,seed', [(6, 4, 0), (5, 3, 1), (4, 4, 2), (3, 1, 3), (6, 2, 4)])
def test_matches_brute_force_on_the_full_cost(q, g, seed):
    torch.manual_seed(seed)
    k, h, w, d = 4, 5, 6, 8
    args = (torch.randn(q, k + 1), torch.randn(q, h, w) * 2, torch.randn(q, d) * 0.3,
            torch.randint(0, k, (g,)), torch.rand(g, h, w) > 0.6, torch.randn(g, d) * 0.3)
    m = MaskHungarianMatcher()
    pair = torch.tensor([[float(_pair_cost(m, *args, i, j)) for j in range(g)] for i in range(q)])
    torch.testing.assert_close(m.cost_matrix(*args), pair, atol=1e-5, rtol=1e-5)
    qi, gi = m.assign(*args)
    got = pair[qi, gi].sum()
    best = min(sum(pair[perm[j], j] for j in range(g)) for perm in itertools.permutations(range(q), g))
    assert sorted(gi.tolist()) == list(range(g))
    assert float(got) == pytest.approx(float(best), abs=1e-5)


def test_no_gt_gives_no_match():
    qi, gi = MaskHungarianMatcher().assign(torch.randn(3, 5), torch.randn(3, 4, 4), torch.randn(3, 8),
                                           torch.zeros(0, dtype=torch.long), torch.zeros(0, 4, 4, dtype=torch.bool),
                                           torch.zeros(0, 8))
    assert len(qi) == len(gi) == 0
