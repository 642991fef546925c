"""Camera depth: a per-pixel depth distribution (DepthNet) and its use as a lifting prior."""
from .depth_net import DepthNet
from .depth_weight import depth_weights

__all__ = ['DepthNet', 'depth_weights']
