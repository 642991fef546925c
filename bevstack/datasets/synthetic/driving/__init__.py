"""The driving world: a grid town with lanes, agents on the lane graph and the nuScenes rig."""
from .generate import generate_world, split_scene_names

__all__ = ['generate_world', 'split_scene_names']
