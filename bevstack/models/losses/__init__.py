"""Losses (LOSSES registry): focal, L1, BCE and dice."""
from .focal_loss import FocalLoss, sigmoid_focal_loss
from .l1_loss import L1Loss
from .seg_losses import BinaryCrossEntropyLoss, DiceLoss
from .weighted_ce import WeightedCrossEntropyLoss, enet_class_weights
