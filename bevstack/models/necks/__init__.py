"""Necks (NECKS registry)."""
from .bev_upsample import BEVUpsampleNeck
from .fpn import FPN

__all__ = ['BEVUpsampleNeck', 'FPN']
