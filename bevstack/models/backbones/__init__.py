"""Image and BEV backbones (BACKBONES registry)."""
from .bev_unet import BEVUNet
from .resnet import ResNet
from .swin_bev import SwinBEVBackbone

__all__ = ['BEVUNet', 'ResNet', 'SwinBEVBackbone']
