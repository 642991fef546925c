"""GraphPredictor: what every onnxruntime predictor shares: its export.json (of one ``KIND``), the session,
a checked run of the graph and the engine's ``forward(batch, mode='predict')``."""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np
import torch.nn as nn

from .manifest import ExportManifest, ManifestError, check_inputs, load_manifest
from .runtime import ort_session

__all__ = ['GraphPredictor']


class GraphPredictor(nn.Module):
    """Base of the predictors: subclasses set ``KIND`` (export.json's kind) and define ``predict(batch)``."""

    KIND = ''

    def __init__(self, onnx_path: str, threads: Optional[int] = None, providers: Optional[Sequence[str]] = None,
                 manifest: Optional[ExportManifest] = None):
        super().__init__()
        self.path = onnx_path
        self.manifest = manifest or load_manifest(onnx_path)
        if self.manifest.kind != self.KIND:
            raise ManifestError(f'{onnx_path} is a {self.manifest.kind!r} export; {type(self).__name__} runs '
                                f'{self.KIND!r} exports (bevstack.deploy.open_predictor picks the right one)')
        self.session = ort_session(onnx_path, threads, providers)

    def run_graph(self, arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        """The graph's outputs (numpy) of ``arrays``, checked against export.json's inputs first."""
        check_inputs(self.manifest, arrays, self.path)
        names = self.manifest.output_names()
        return dict(zip(names, self.session.run(names, {n: arrays[n] for n in self.manifest.inputs})))

    def forward(self, batch: dict, mode: str = 'predict'):
        if mode != 'predict':
            raise ValueError(f"{type(self).__name__} runs inference only: mode must be 'predict', got {mode!r}")
        return self.predict(batch)
