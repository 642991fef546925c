"""The synthetic world kinds by name (the `--world` option of tools/create_data.py synthetic)."""
from __future__ import annotations

WORLDS = ('driving', 'offroad', 'robot', 'indoor')
_PLANNED = {'robot': 'issue 24 (ground-robot world: 4-camera rig, ramps, steps, vegetation, overhangs)',
}


def world_generator(name: str):
    """The generate function of world `name` (driving: generate_world, offroad: generate_offroad_world, ...)."""
    if name == 'driving':
        from .driving import generate_world
        return generate_world
    if name == 'offroad':
        from .offroad import generate_offroad_world
        return generate_offroad_world
    if name == 'indoor':
        from .indoor import generate_indoor_world
        return generate_indoor_world
    if name in _PLANNED:
        raise NotImplementedError(f'--world {name}: not built yet ({_PLANNED[name]}); it is to be a subpackage '
                                  f'bevstack/datasets/synthetic/{name}/ on synthetic.core (see docs/synthetic_world.md)')
    raise ValueError(f'--world {name!r}: expected one of {WORLDS}')
