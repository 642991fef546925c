"""``export.json``: what an exported ONNX model was made from and what it takes and returns."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Dict, List, Optional, Sequence

import numpy as np

from ..errors import BevstackError

__all__ = ['ManifestError', 'ExportManifest', 'file_sha256', 'text_sha256', 'load_manifest', 'check_inputs', 'MANIFEST_NAME']


class ManifestError(BevstackError, ValueError):
    """An export.json that is not one, or inputs unlike what it records (names both shapes)."""

MANIFEST_NAME = 'export.json'


def file_sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, 'rb') as f:
        for chunk in iter(lambda: f.read(1 << 20), b''):
            digest.update(chunk)
    return digest.hexdigest()


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


@dataclasses.dataclass
class ExportManifest:
    """One exported graph. ``inputs`` / ``outputs``: name -> dict(shape, dtype) (``'B'`` for a dynamic
    batch); ``state``: streaming models' carried tensors, output name -> the input it feeds next frame."""
    kind: str  # 'single_frame', 'streaming' or a map family's ('semelev', 'drivable'): deploy/families.py
    inputs: Dict[str, dict]
    outputs: Dict[str, dict]
    opset: int
    dynamic_batch: bool
    config: Optional[str] = None
    config_sha256: Optional[str] = None
    model_sha256: Optional[str] = None  # of the resolved model section (covers _base_ and overrides)
    checkpoint: Optional[str] = None
    checkpoint_sha256: Optional[str] = None  # None: random weights
    torch_version: str = ''
    onnx_version: str = ''
    exporter: str = ''
    state: Dict[str, str] = dataclasses.field(default_factory=dict)
    # streaming: num_history, history_seconds, tracker (its config), after_tracker (head names),
    # internal (outputs that feed the motion graph), motion (its file, inputs, outputs, parity)
    stream: Dict[str, object] = dataclasses.field(default_factory=dict)
    parity: Dict[str, float] = dataclasses.field(default_factory=dict)  # max |onnxruntime - eager| at export
    # the spatial cross-attention's baked per-camera query sets (static_hits.bake_hit_sets); {}: every query
    hit_sets: Dict[str, object] = dataclasses.field(default_factory=dict)
    extra: Dict[str, object] = dataclasses.field(default_factory=dict)
    # the Python post-processing a predictor runs after the graph (the drivable rejection's config); {}: none
    postprocess: Dict[str, object] = dataclasses.field(default_factory=dict)

    def save(self, path: str) -> None:
        tmp = f'{path}.tmp'
        with open(tmp, 'w') as f:
            json.dump(dataclasses.asdict(self), f, indent=2)  # key order = the graph's input / output order
        os.replace(tmp, path)

    @classmethod
    def from_dict(cls, data: dict, source: str = '<dict>') -> 'ExportManifest':
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        missing = sorted(f.name for f in dataclasses.fields(cls)
                         if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
                         and f.name not in data)
        if unknown or missing:
            raise ManifestError(f'{source}: not an export.json of bevstack.deploy (missing keys {missing}, '
                             f'unknown keys {unknown}); re-export with tools/export.py')
        return cls(**data)

    def input_names(self) -> List[str]:
        return list(self.inputs)

    def output_names(self) -> List[str]:
        return list(self.outputs)


def load_manifest(onnx_path: str) -> ExportManifest:
    """The ``export.json`` beside ``onnx_path`` (tools/export.py writes both)."""
    path = os.path.join(os.path.dirname(os.path.abspath(onnx_path)), MANIFEST_NAME)
    if not os.path.isfile(path):
        raise FileNotFoundError(f'{path} not found: an ONNX model needs the export.json that tools/export.py '
                                f'writes beside it ({onnx_path}); re-export it')
    with open(path) as f:
        return ExportManifest.from_dict(json.load(f), path)


def _shape_ok(expected: Sequence, got: Sequence[int]) -> bool:
    return len(expected) == len(got) and all(e == 'B' or int(e) == int(g) for e, g in zip(expected, got))


def check_inputs(manifest: ExportManifest, arrays: Dict[str, np.ndarray], source: str = 'the ONNX model') -> None:
    """Raise before running when an input's name, shape or dtype differs from what was exported."""
    missing = [name for name in manifest.inputs if name not in arrays]
    if missing:
        raise KeyError(f'{source} needs inputs {manifest.input_names()}, missing {missing}')
    for name, spec in manifest.inputs.items():
        arr = arrays[name]
        if not _shape_ok(spec['shape'], arr.shape):
            raise ManifestError(f"{source} was exported for {name} of shape {tuple(spec['shape'])} (export.json) but "
                             f'got {tuple(arr.shape)}: resize the images / use the exported camera count, or '
                             f'export again for this shape (tools/export.py, --dynamic-batch for any batch)')
        if str(arr.dtype) != spec['dtype']:
            raise ManifestError(f"{source}: {name} must be {spec['dtype']} (export.json), got {arr.dtype}")
