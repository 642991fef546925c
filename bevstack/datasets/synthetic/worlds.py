"""The synthetic world kinds by name (the `--world` option of tools/create_data.py synthetic)."""
from __future__ import annotations

WORLDS = ('driving', 'offroad', 'robot', 'indoor')


def world_generator(name: str):
    """The generate function of world `name` (driving: generate_world, offroad: generate_offroad_world,
    robot: generate_robot_world, indoor: generate_indoor_world)."""
    if name == 'driving':
        from .driving import generate_world
        return generate_world
    if name == 'offroad':
        from .offroad import generate_offroad_world
        return generate_offroad_world
    if name == 'robot':
        from .robot import generate_robot_world
        return generate_robot_world
    if name == 'indoor':
        from .indoor import generate_indoor_world
        return generate_indoor_world
    raise ValueError(f'--world {name!r}: expected one of {WORLDS}')
