"""bevstack.models (see docs/architecture.md): importing it registers every model component."""
import importlib

from . import attention, backbones, encoders, necks  # noqa: F401

# Subpackages built by other areas; a missing one is skipped, any other import error is raised.
for _name in ('utils', 'losses', 'heads', 'detectors'):
    try:
        importlib.import_module(f'{__name__}.{_name}')
    except ModuleNotFoundError as _err:
        if _err.name != f'{__name__}.{_name}':
            raise
