"""Image backbones (BACKBONES registry)."""
from .resnet import ResNet

__all__ = ['ResNet']
