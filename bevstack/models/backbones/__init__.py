"""Image and BEV backbones (BACKBONES registry)."""
from .resnet import ResNet
from .swin_bev import SwinBEVBackbone

__all__ = ['ResNet', 'SwinBEVBackbone']
