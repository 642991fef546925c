"""Deployment: ONNX export of the models and an onnxruntime predictor with the eager ``predict`` output.

``export_model`` writes ``model.onnx`` + ``export.json`` (manifest.py); ``OnnxPredictor`` runs it with
the eager model's per-sample prediction dicts (docs/deployment.md). A temporal model exports in
streaming form (stream_export.py: the history state as graph inputs and outputs, a motion graph after
the tracker); ``StreamingOnnxPredictor`` carries the state (``StreamState``) frame by frame;
``open_predictor`` picks the predictor of an export (dispatch.py, above both forms). tools/export.py
picks the family's export by ``model.type`` (families.py: camera_det_export.py, semelev_export.py,
drivable_export.py, indoorbev_export.py: a fixed-capacity LiDAR scan in, ``IndoorBEVOnnxPredictor``; the
dense-map families share map_export.py). onnx / onnxruntime are the
``deploy`` extra: ``pip install -e .[deploy]``.
"""
from .manifest import ExportManifest, check_inputs, file_sha256, load_manifest
from .prepare import prepare_for_export
from .onnx_export import ExportError, ExportWrapper
from .predictor import OnnxPredictor, split_outputs
from .runtime import require
from .stream_export import export_streaming
from .stream_predictor import StreamingOnnxPredictor
from .stream_state import StreamState
from .indoorbev_export import export_indoorbev
from .indoorbev_predictor import IndoorBEVOnnxPredictor
from .dispatch import export_model, open_predictor

__all__ = ['ExportManifest', 'check_inputs', 'file_sha256', 'load_manifest', 'prepare_for_export', 'ExportError',
           'ExportWrapper', 'export_model', 'OnnxPredictor', 'split_outputs', 'require', 'export_streaming',
           'StreamingOnnxPredictor', 'StreamState', 'open_predictor', 'export_indoorbev', 'IndoorBEVOnnxPredictor']
