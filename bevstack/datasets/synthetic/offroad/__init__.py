"""The off-road world (issue 25): a winding track with a semi-road margin, non-drivable
road-textured patches, a rectified stereo pair, GT depth and drivability labels."""
from .generate import generate_offroad_world, subsets

__all__ = ['generate_offroad_world', 'subsets']
