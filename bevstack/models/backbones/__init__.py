"""Image and BEV backbones (BACKBONES registry)."""
from .bev_unet import BEVUNet
from .mix_transformer import MixVisionTransformer
from .resnet import ResNet
from .swin_bev import SwinBEVBackbone

__all__ = ['BEVUNet', 'MixVisionTransformer', 'ResNet', 'SwinBEVBackbone']
