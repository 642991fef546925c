"""Necks (NECKS registry)."""
from .fpn import FPN

__all__ = ['FPN']
