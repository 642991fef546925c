"""Image backbones (BACKBONES registry)."""
from .mix_transformer import MixVisionTransformer
from .resnet import ResNet

__all__ = ['ResNet', 'MixVisionTransformer']
