"""The indoor LiDAR world (issue 26): rooms, a corridor, the 9 indoor classes built from the core
primitives, MID-360-like scans and true BEV footprint polygons."""
from .generate import FOOTPRINT_DIR, POINT_INSTANCE_DIR, generate_indoor_world
from .objects import INDOOR_CLASSES, IRREGULAR_CLASSES

__all__ = ['FOOTPRINT_DIR', 'INDOOR_CLASSES', 'IRREGULAR_CLASSES', 'POINT_INSTANCE_DIR', 'generate_indoor_world']
