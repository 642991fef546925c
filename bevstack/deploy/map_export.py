"""Export and run the dense-map families (semantic/elevation BEV, drivable segmentation): one graph from
named tensor inputs to per-sample maps (B, ...), no ``valid`` rows. Shared by semelev_export.py and
drivable_export.py.

Parity: an argmax output (labels, bin-centre elevations) may flip where two classes score within float
noise, so an output passes when at most ``NEAR_TIE_FRACTION`` of its elements differ beyond ``atol``;
export.json records each output's max |ORT - eager| (integers: differing elements) and, under
``<name>.n_differ``, the count beyond ``atol``.
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional

import numpy as np
import torch
import torch.nn as nn

from .graph_predictor import GraphPredictor
from .manifest import MANIFEST_NAME, ExportManifest
from .onnx_export import DEFAULT_OPSET, ExportError, _spec, _trace_export, max_abs_diff
from .runtime import ort_session, require

__all__ = ['NEAR_TIE_FRACTION', 'export_maps', 'map_parity', 'MapOnnxPredictor']

NEAR_TIE_FRACTION = 1e-3  # elements of an output allowed to differ (argmax near-ties)


def _n_differ(a: np.ndarray, b: np.ndarray, atol: float) -> int:
    if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer):
        return int((a != b).sum())
    return int((np.abs(a.astype(np.float64) - b.astype(np.float64)) > atol).sum())


def map_parity(got: Dict[str, np.ndarray], eager: Dict[str, np.ndarray], atol: float = 1e-4,
               source: str = 'the ONNX model') -> Dict[str, float]:
    """Per output max |got - eager| and ``name.n_differ``; ExportError when a shape differs or more than
    ``NEAR_TIE_FRACTION`` of an output's elements differ beyond ``atol``."""
    out, bad = {}, {}
    for name, ref in eager.items():
        if got[name].shape != ref.shape:
            raise ExportError(f'{source}: {name} is {got[name].shape} under onnxruntime, {ref.shape} eager')
        out[name] = max_abs_diff(got[name], ref)
        out[f'{name}.n_differ'] = float(_n_differ(got[name], ref, atol))
        if out[f'{name}.n_differ'] > NEAR_TIE_FRACTION * max(ref.size, 1):
            bad[name] = int(out[f'{name}.n_differ'])
    if bad:
        raise ExportError(f'{source}: onnxruntime differs from eager beyond {atol} on more than '
                          f'{NEAR_TIE_FRACTION:g} of the elements of {bad} (count shown): a data-dependent branch '
                          'or size was frozen by the trace')
    return out


def export_maps(wrapper: nn.Module, inputs: Dict[str, torch.Tensor], out_dir: str, kind: str,
                opset: Optional[int] = None, dynamic_batch: bool = False, verify: bool = True,
                postprocess: Optional[dict] = None, **provenance) -> ExportManifest:
    """``wrapper(*inputs.values())`` -> a dict of (B, ...) maps, traced to ``out_dir/model.onnx`` +
    ``export.json`` of ``kind`` (its predictor: families.py); ``postprocess``: the predictor's Python step."""
    opset = DEFAULT_OPSET if opset is None else opset
    provenance.pop('tracker', None)
    onnx = require('onnx')
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, 'model.onnx')
    wrapper.eval()
    names_in = list(inputs)
    args = tuple(inputs[n].float().contiguous() for n in names_in)
    with torch.no_grad():
        eager = wrapper(*args)
    names_out = list(eager)

    class _Tuple(nn.Module):  # torch.onnx.export traces tuple outputs
        def __init__(self, inner):
            super().__init__()
            self.model = inner

        def forward(self, *xs):
            out = self.model(*xs)
            return tuple(out[k] for k in names_out)

    tupled = _Tuple(wrapper).eval()
    dynamic_axes = {n: {0: 'B'} for n in names_in + names_out} if dynamic_batch else None
    _trace_export(tupled, args, path, names_in, names_out, opset, dynamic_axes)
    onnx.checker.check_model(path)
    manifest = ExportManifest(
        kind=kind, opset=opset, dynamic_batch=dynamic_batch,
        inputs={n: _spec(t, dynamic_batch) for n, t in zip(names_in, args)},
        outputs={n: _spec(t, dynamic_batch) for n, t in eager.items()},
        torch_version=torch.__version__, onnx_version=onnx.__version__,
        exporter='torch.onnx.export(dynamo=False) (TorchScript tracer)', postprocess=dict(postprocess or {}),
        **provenance)
    if verify:
        got = ort_session(path).run(names_out, {n: t.numpy() for n, t in zip(names_in, args)})
        manifest.parity = map_parity(dict(zip(names_out, got)), {k: v.numpy() for k, v in eager.items()},
                                     source=path)
    manifest.save(os.path.join(out_dir, MANIFEST_NAME))
    return manifest


class MapOnnxPredictor(GraphPredictor):
    """A map family's ``model.onnx`` + export.json; ``predict(batch)`` -> one dict per sample:
    ``sample_token`` and each graph output's (...) map; subclasses add their ``KIND`` and post-processing."""

    def run(self, arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        return self.run_graph(arrays)

    def predict_tensors(self, batch: dict) -> Dict[str, torch.Tensor]:
        arrays = {n: batch[n].detach().cpu().float().numpy() for n in self.manifest.inputs}
        return {k: torch.from_numpy(v) for k, v in self.run(arrays).items()}

    def predict(self, batch: dict) -> List[dict]:
        out = self.predict_tensors(batch)
        metas = batch.get('metas') or [{} for _ in range(next(iter(out.values())).shape[0])]
        return [dict(sample_token=m.get('sample_token'), **{k: v[i] for k, v in out.items()})
                for i, m in enumerate(metas)]
