"""The ground-robot world (issue 24): industrial / urban / natural environments with ramps, steps,
rubble, vegetation, trees and overhangs, the seed-000 4-camera rig, depth and raw semantic images."""
from .generate import environment_roles, generate_robot_world

__all__ = ['environment_roles', 'generate_robot_world']
