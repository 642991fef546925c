"""A synthetic world written in the nuScenes format (tables, map expansion, camera images, LiDAR).

`generate_world` is the entry point; see docs/synthetic_world.md.
"""
from .generate import generate_world, split_scene_names

__all__ = ['generate_world', 'split_scene_names']
