"""StreamingOnnxPredictor: the temporal model's streaming export under onnxruntime, frame by frame.

Per frame (stream order, one scene after another): the state inputs from ``StreamState`` -> ``model.onnx``
-> the state outputs pushed for the next frame; the tracker (``HistoryVelocity``, built from export.json)
on the kept boxes (``stream_tracking.track_decoded``, the eager decode's own step) -> ``motion.onnx`` on
the tracked boxes. ``predict(batch)`` equals the eager temporal model's streamed ``predict``.
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
import torch.nn as nn

from ..models.temporal.stream_tracking import track_decoded
from .graph_predictor import GraphPredictor
from .manifest import ExportManifest
from .predictor import split_outputs
from .runtime import ort_session
from .static_hits import check_overflow
from .stream_state import StreamState

__all__ = ['StreamingOnnxPredictor']


def _tracker(cfg: Optional[dict]) -> Optional[nn.Module]:
    if not cfg:
        return None
    import bevstack.models.temporal  # noqa: F401  (registers HistoryVelocity)
    from ..registry import TRACKERS
    return TRACKERS.build(dict(cfg)).eval()


class StreamingOnnxPredictor(GraphPredictor):
    """``model.onnx`` (+ ``motion.onnx``) of a ``'streaming'`` export.json; ``predict(batch)`` as the eager
    temporal model, samples taken in order (a batch may hold consecutive frames of a scene)."""

    KIND = 'streaming'
    streams = True  # the engine feeds it whole scenes in time order (models.temporal.streaming)

    def __init__(self, onnx_path: str, threads: Optional[int] = None, providers: Optional[Sequence[str]] = None,
                 manifest: Optional[ExportManifest] = None):
        super().__init__(onnx_path, threads, providers, manifest)
        stream = self.manifest.stream
        motion = stream.get('motion')
        self.motion = ort_session(os.path.join(os.path.dirname(os.path.abspath(onnx_path)), motion['file']),
                                  threads, providers) if motion else None
        self.tracker = _tracker(stream.get('tracker'))
        shapes = {inp: self.manifest.inputs[inp]['shape'][2:] for inp in self.manifest.state.values()}
        self.state = StreamState(stream['num_history'], stream['history_seconds'], shapes)
        self.hidden = set(stream.get('internal', ())) | set(self.manifest.state)  # not predictions

    def reset_cache(self) -> None:
        """Start from zeros (a new pass over the data); a new scene does so on its own."""
        self.state.reset()
        if self.tracker is not None:
            self.tracker.reset_cache()

    def run_frame(self, img: np.ndarray, ego2img: np.ndarray, meta: dict) -> Dict[str, torch.Tensor]:
        """One frame (1, N_cam, 3, H, W), (1, N_cam, 4, 4) + its meta -> the fixed-size outputs (1, K, ...)
        with the tracked boxes and the forecasts; the state moves on to this frame."""
        arrays = dict(img=img, ego2img=ego2img, **self.state.inputs(meta))
        raw = self.run_graph(arrays)
        check_overflow(raw, self.manifest.hit_sets, self.path)  # before the state moves on
        self.state.push(meta, {inp: raw[out][0] for out, inp in self.manifest.state.items()})
        res = {k: torch.from_numpy(v) for k, v in raw.items() if k not in self.hidden}
        if self.tracker is None:
            return res
        tracked = track_decoded(self.tracker, res, [meta])
        res['boxes'] = tracked['boxes']
        if self.motion is not None:
            feeds = dict(raw, **{k: v.numpy() for k, v in tracked.items()},
                         **{k: arrays[k] for k in ('hist_bev', 'prev2cur', 'hist_valid')})
            spec = self.manifest.stream['motion']
            got = self.motion.run(list(spec['outputs']), {n: feeds[n] for n in spec['inputs']})
            res.update({k: torch.from_numpy(v) for k, v in zip(spec['outputs'], got)})
        return res

    def predict_tensors(self, batch: dict) -> Dict[str, torch.Tensor]:
        """Fixed-size outputs (B, K, ...) of the batch's samples, run one after another."""
        metas = batch.get('metas')
        if not metas:
            raise KeyError('StreamingOnnxPredictor needs batch["metas"] (scene_token, timestamp, ego2global)')
        img, ego2img = (batch[k].detach().cpu().float().numpy() for k in ('img', 'ego2img'))
        frames: List[Dict[str, torch.Tensor]] = [self.run_frame(img[i:i + 1], ego2img[i:i + 1], meta)
                                                 for i, meta in enumerate(metas)]  # over the B samples
        return {k: torch.cat([f[k] for f in frames]) for k in frames[0]}

    def predict(self, batch: dict) -> List[dict]:
        return split_outputs(self.predict_tensors(batch), batch.get('metas'))

