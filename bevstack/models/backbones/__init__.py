"""Image and BEV backbones (BACKBONES registry)."""
from .bev_unet import BEVUNet
from .resnet import ResNet

__all__ = ['BEVUNet', 'ResNet']
