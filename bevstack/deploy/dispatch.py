"""The two entry points that pick single-frame or streaming: ``export_model`` and ``open_predictor``.

They sit above both forms so neither form's module imports the other.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import torch
import torch.nn as nn

from .indoorbev_export import export_indoorbev, is_point_model
from .manifest import ExportManifest, load_manifest
from .onnx_export import export_single_frame
from .stream_export import STREAM_OPSET, export_streaming, is_streaming

__all__ = ['export_model', 'open_predictor']


def export_model(model: nn.Module, sample: Dict[str, torch.Tensor], out_dir: str, opset: Optional[int] = None,
                 dynamic_batch: bool = False, verify: bool = True, **provenance) -> ExportManifest:
    """``model`` (prepared: ``prepare_for_export``) traced on ``sample`` (img, ego2img) ->
    ``out_dir/model.onnx`` + ``out_dir/export.json``; ``provenance``: config/checkpoint fields of the manifest
    (and ``tracker``, a streaming model's tracker config). ``opset``: 17 single-frame, 20 streaming."""
    if is_point_model(model):  # IndoorBEV: a LiDAR scan (points, num_points) in, masks out (opset 18)
        return export_indoorbev(model, sample, out_dir, opset, dynamic_batch, verify, **provenance)
    if is_streaming(model):  # the temporal model: the history state as graph inputs and outputs
        return export_streaming(model, sample, out_dir, STREAM_OPSET if opset is None else opset, dynamic_batch,
                                verify, **provenance)
    return export_single_frame(model, sample, out_dir, opset, dynamic_batch, verify, **provenance)


def open_predictor(onnx_path: str, threads: Optional[int] = None, providers: Optional[Sequence[str]] = None) -> nn.Module:
    """The predictor of an export: its manifest ``kind``'s class (families.py: ``OnnxPredictor`` single-frame,
    ``StreamingOnnxPredictor``, the map families' predictors)."""
    from .families import predictor_class  # the family modules import this one
    manifest = load_manifest(onnx_path)
    return predictor_class(manifest.kind, onnx_path)(onnx_path, threads, providers, manifest)
