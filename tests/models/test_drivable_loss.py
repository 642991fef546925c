"""ENet class weights and the weighted cross-entropy (issue 25 section 7)."""
import math

import numpy as np
import pytest
import torch

from bevstack.models.losses import WeightedCrossEntropyLoss, enet_class_weights


def test_enet_weights_of_the_seed_balance():
    w = enet_class_weights([0.80, 0.15, 0.05])
    assert w == pytest.approx([1.6699, 6.3693, 14.7801], abs=1e-4)


def test_absent_class_gets_the_largest_weight_with_a_warning():
    with pytest.warns(UserWarning, match='no pixel'):
        w = enet_class_weights([90, 10, 0])
    assert w[2] == pytest.approx(1 / math.log(1.02)) and w[2] == pytest.approx(50.5, abs=0.01)
    with pytest.raises(ValueError, match='non-negative'):
        enet_class_weights([-1, 2, 3])


def test_loss_equals_the_hand_computed_two_pixel_case():
    """-sum_i w_i y_i log softmax(x)_i over two pixels, divided by the weights of their targets."""
    loss = WeightedCrossEntropyLoss(class_weight='enet', class_counts=[80, 15, 5])
    logits = torch.tensor([[2.0, 0.0, -1.0], [0.5, 1.5, 0.0]]).T.reshape(1, 3, 1, 2)  # pixel 0, pixel 1
    target = torch.tensor([[[0, 2]]])
    w = enet_class_weights([80, 15, 5])
    lp0 = 2.0 - math.log(math.exp(2.0) + math.exp(0.0) + math.exp(-1.0))
    lp1 = 0.0 - math.log(math.exp(0.5) + math.exp(1.5) + math.exp(0.0))
    expected = -(w[0] * lp0 + w[2] * lp1) / (w[0] + w[2])
    assert loss(logits, target).item() == pytest.approx(expected, rel=1e-6)


def test_ignored_pixels_do_not_count_and_enet_needs_counts():
    loss = WeightedCrossEntropyLoss(class_weight=[1.0, 2.0, 3.0])
    logits = torch.randn(1, 3, 1, 2)
    full = loss(logits, torch.tensor([[[1, 255]]]))
    single = loss(logits[..., :1], torch.tensor([[[1]]]))
    assert full.item() == pytest.approx(single.item())
    assert loss(logits, torch.full((1, 1, 2), 255)).item() == 0.0
    with pytest.raises(ValueError, match='class_counts'):
        WeightedCrossEntropyLoss(class_weight='enet', num_classes=3)(logits, torch.tensor([[[1, 0]]]))
    assert np.isfinite(loss(logits, torch.tensor([[[0, 2]]])).item())
