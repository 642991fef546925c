"""Which deploy module exports a model family and runs its export: a table keyed by the detector type.

Each family module (imported on use) provides ``export_cli(cfg, model, args, **provenance) ->
ExportManifest`` (tools/export.py's arguments: the module builds its own export sample, prepares the
model and writes ``model.onnx`` + ``export.json``) and ``KINDS``: the manifest ``kind`` values it writes
-> the predictor class that runs them (``open_predictor``). docs/deployment.md has the family table.
"""
from __future__ import annotations

import importlib
from types import ModuleType
from typing import Dict, Optional

from ..errors import UsageError

__all__ = ['FAMILIES', 'family_module', 'predictor_class']

FAMILIES: Dict[str, str] = {
    'MultiTaskBEVDetector': 'bevstack.deploy.camera_det_export',
    'TemporalMultiTaskBEVDetector': 'bevstack.deploy.camera_det_export',
    'CoarseFineBEVDetector': 'bevstack.deploy.semelev_export',
    'ImageSegmentor': 'bevstack.deploy.drivable_export',
    'LidarMaskBEVDetector': 'bevstack.deploy.indoorbev_export',  # IndoorBEV (LiDAR): helper export5b's file
}


def _load(path: str) -> Optional[ModuleType]:
    """The family module, or None while its file is not in this tree (a family still being built)."""
    try:
        return importlib.import_module(path)
    except ModuleNotFoundError as err:
        if err.name != path:
            raise
        return None


def family_module(model_type: str, source: str = 'the config') -> ModuleType:
    """The deploy module of detector type ``model_type``; UsageError naming the families if none."""
    path = FAMILIES.get(model_type)
    if path is None:
        raise UsageError(f'{source}: model.type={model_type!r} has no ONNX export; exported families: '
                         f'{sorted(FAMILIES)} (docs/deployment.md)')
    module = _load(path)
    if module is None:
        raise NotImplementedError(f'{source}: the ONNX export of {model_type} ({path}) is not built yet '
                                  '(issue 27; docs/deployment.md)')
    return module


def predictor_class(kind: str, source: str = 'export.json'):
    """The predictor class of a manifest ``kind`` (each family module's ``KINDS``)."""
    for path in dict.fromkeys(FAMILIES.values()):
        module = _load(path)
        if module is not None and kind in getattr(module, 'KINDS', {}):
            return module.KINDS[kind]
    raise UsageError(f'{source}: kind={kind!r} is no export kind of this bevstack (re-export with tools/export.py)')
