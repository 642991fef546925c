"""Synthetic worlds written in the nuScenes format (tables, map expansion, camera images, LiDAR).

Each world is a subpackage (`driving`, `offroad`) on the shared rendering core (`core`);
`generate_world` is the driving world's entry point; see docs/synthetic_world.md.
"""
from .driving import generate_world, split_scene_names

__all__ = ['generate_world', 'split_scene_names']
