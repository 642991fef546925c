"""bevstack: camera-first, multi-task BEV perception (detection, map segmentation, motion)."""
__version__ = '0.1.0'
