"""The temporal model in streaming form: the history state as graph inputs, this frame's state as outputs.

``model.onnx``: (img, ego2img, hist_bev, [hist_values], prev2cur, hist_valid) -> the heads before the
tracker (det, map), ``cur_bev`` / ``cur_values`` (the state for the next frame) and, when a tracker
sits between the heads, the fused ``bev`` and the decoded rows' ``queries``. ``motion.onnx`` (only
then): the heads after the tracker (``TemporalGRUMotionHead.decode_rows``) on those, the tracked boxes
and the tracks. Both trace the eager code (``TemporalMultiTaskBEVDetector`` with
``batch['stream_state']``); the tracker (``HistoryVelocity``) runs in Python between them
(``stream_predictor.StreamingOnnxPredictor``). ``affine_grid`` (the history warp) needs opset 20.
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional, Tuple

import torch
import torch.nn as nn

from ..models.temporal.bev_warp import relative_pose
from ..models.temporal.stream_tracking import TRACK_KEYS
from ..models.utils.det_common import gather_rows
from .manifest import MANIFEST_NAME, ExportManifest
from .onnx_export import INPUT_NAMES, ExportError, _spec, _trace_export, check_parity, ordered_outputs
from .runtime import require
from .static_hits import baked_summary

__all__ = ['STREAM_OPSET', 'StreamingWrapper', 'MotionWrapper', 'export_streaming', 'is_streaming']

STREAM_OPSET = 20  # AffineGrid (the history warp's F.affine_grid) is an ONNX operator from opset 20
STATE = {'cur_bev': 'hist_bev', 'cur_values': 'hist_values'}  # state output -> the input it feeds next frame


def is_streaming(model: nn.Module) -> bool:
    return hasattr(getattr(model, 'bev_encoder', None), 'stream_history')


class StreamingWrapper(nn.Module):
    """(img, ego2img, hist_bev, [hist_values], prev2cur, hist_valid) -> the graph-1 outputs in
    ``output_names`` order (see the module doc)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model, self.folds = model, model.bev_encoder.folds_alignment
        self.after = model.after_tracker()
        self.before = [n for n in model.head_order if n not in self.after]
        self.input_names = list(INPUT_NAMES) + ['hist_bev'] + (['hist_values'] if self.folds else []) + \
            ['prev2cur', 'hist_valid']
        self.output_names: List[str] = []

    def forward(self, *inputs: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        named = dict(zip(self.input_names, inputs))
        state = {k: named[k] for k in ('hist_bev', 'hist_values', 'prev2cur', 'hist_valid') if k in named}
        batch = dict(img=named['img'], ego2img=named['ego2img'], stream_state=state)
        bev = self.model.extract_bev(batch)
        context: dict = {}
        out = self.model.decode_heads(bev, batch, self.before, context)
        if self.after:
            out.update(bev=bev, queries=gather_rows(context['det.queries'], context['det.index']))
        out['cur_bev'] = batch['temporal']['cur_bev']
        if self.folds:
            out['cur_values'] = batch['temporal']['cur_values']
        return ordered_outputs(self, out)


class MotionWrapper(nn.Module):
    """(bev, hist_bev, prev2cur, hist_valid, queries, boxes, tracks...) -> the after-tracker head's
    ``trajs``, ``traj_scores`` (``decode_rows``)."""

    def __init__(self, model: nn.Module, names: List[str], track_keys: List[str]):
        super().__init__()
        heads = [model.heads[n] for n in names]
        if len(heads) != 1 or not hasattr(heads[0], 'decode_rows'):
            raise ExportError(f'the streaming export runs one head after the tracker with decode_rows (the motion '
                              f'head); heads {names} ({[type(h).__name__ for h in heads]}) are not supported')
        self.head = heads[0]
        self.input_names = ['bev', 'hist_bev', 'prev2cur', 'hist_valid', 'queries', 'boxes'] + list(track_keys)
        self.output_names = ['trajs', 'traj_scores']

    def forward(self, *inputs: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        x = dict(zip(self.input_names, inputs))
        temporal = dict(hist_raw=x['hist_bev'], prev2cur=x['prev2cur'], hist_valid=x['hist_valid'])
        context = {f'det.{k}': x[k] for k in TRACK_KEYS if k in x}
        out = self.head.decode_rows(x['bev'], temporal, x['boxes'], x['queries'], context)
        return tuple(out[k] for k in self.output_names)


def sample_state(model: nn.Module, sample: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
    """A traced history: random BEVs, the oldest frame missing, the ego driving 2 m per frame."""
    enc, k = model.bev_encoder, model.bev_encoder.num_history
    with torch.no_grad():
        cur = model.spatial_bev(dict(sample))
    g = torch.Generator().manual_seed(0)
    hist = torch.randn(1, k, *cur.shape[1:], generator=g)
    poses = torch.eye(4, dtype=torch.float64).repeat(1, k, 1, 1)
    poses[0, :, 0, 3] = torch.arange(k, dtype=torch.float64) * 2.0
    cur_pose = torch.eye(4, dtype=torch.float64)
    cur_pose[0, 3] = 2.0 * k
    state = dict(hist_bev=hist, prev2cur=relative_pose(poses, cur_pose.expand(1, k, 4, 4)),
                 hist_valid=torch.arange(k)[None] > 0)
    if enc.folds_alignment:
        with torch.no_grad():
            state['hist_values'] = enc.fusion.project_frames(hist.flatten(0, 1)).view(1, k, -1, *hist.shape[3:])
    return state


def sample_tracks(tracker: nn.Module, rows: Tuple[int, int]) -> Dict[str, torch.Tensor]:
    """Random tracks of the decoded rows (B, K) in the tracker's shapes (a traced tracker output)."""
    g = torch.Generator().manual_seed(1)
    b, k = rows
    out = dict(track_past=torch.randn(b, k, tracker.num_history, 2, generator=g) * 5,
               track_past_mask=torch.rand(b, k, tracker.num_history, generator=g) > 0.3)
    if tracker.alternatives:
        out.update(velocity_alternatives=torch.randn(b, k, tracker.alternatives, 2, generator=g) * 3,
                   velocity_alternatives_mask=torch.rand(b, k, tracker.alternatives, generator=g) > 0.5)
    return out


def _export_graph(wrapper: nn.Module, inputs: Tuple[torch.Tensor, ...], path: str, opset: int, verify: bool):
    """Trace + check one graph; (input specs, output specs, parity)."""
    with torch.no_grad():
        outputs = wrapper(*inputs)
    _trace_export(wrapper, inputs, path, wrapper.input_names, wrapper.output_names, opset, None)
    require('onnx').checker.check_model(path)
    parity = check_parity(path, wrapper, inputs, wrapper.input_names, wrapper.output_names) if verify else {}
    spec = lambda names, ts: {n: _spec(t, False) for n, t in zip(names, ts)}  # noqa: E731
    return spec(wrapper.input_names, inputs), spec(wrapper.output_names, outputs), parity, dict(
        zip(wrapper.output_names, outputs))


def export_streaming(model: nn.Module, sample: Dict[str, torch.Tensor], out_dir: str, opset: int = STREAM_OPSET,
                     dynamic_batch: bool = False, verify: bool = True, tracker: Optional[dict] = None,
                     **provenance) -> ExportManifest:
    """The prepared temporal ``model`` traced on ``sample`` (img, ego2img; B = 1) -> ``model.onnx`` (+
    ``motion.onnx``) + ``export.json``; ``tracker``: the config of ``model.history_velocity``."""
    onnx = require('onnx')
    if dynamic_batch or sample['img'].shape[0] != 1:
        raise ExportError('the streaming export runs one frame at a time (each frame needs the previous one\'s '
                          'state): export with --batch 1 and without --dynamic-batch')
    if model.history_velocity is not None and tracker is None:
        raise ExportError('the model tracks with history_velocity: pass its config (tracker=cfg.model.'
                          'history_velocity) so the runtime builds the same tracker')
    os.makedirs(out_dir, exist_ok=True)
    main = StreamingWrapper(model).eval()
    state = sample_state(model, sample)
    named = dict(sample, **state)
    inputs = tuple(named[n].float() if n not in ('prev2cur', 'hist_valid') else named[n] for n in main.input_names)
    ins, outs, parity, eager = _export_graph(main, inputs, os.path.join(out_dir, 'model.onnx'), opset, verify)
    stream = dict(num_history=model.bev_encoder.num_history, history_seconds=model.bev_encoder.history_seconds,
                  tracker=tracker, after_tracker=main.after, internal=[n for n in outs if n in ('bev', 'queries')])
    if main.after:
        tracks = sample_tracks(model.history_velocity, tuple(eager['boxes'].shape[:2]))
        motion = MotionWrapper(model, main.after, list(tracks)).eval()
        named = dict(eager, **state, **tracks)
        m_in, m_out, m_parity, _ = _export_graph(motion, tuple(named[n] for n in motion.input_names),
                                                 os.path.join(out_dir, 'motion.onnx'), opset, verify)
        stream['motion'] = dict(file='motion.onnx', inputs=m_in, outputs=m_out, parity=m_parity)
    manifest = ExportManifest(
        kind='streaming', opset=opset, dynamic_batch=False, inputs=ins, outputs=outs,
        state={k: v for k, v in STATE.items() if k in outs}, stream=stream, parity=parity,
        torch_version=torch.__version__, onnx_version=onnx.__version__,
        exporter='torch.onnx.export(dynamo=False) (TorchScript tracer)', hit_sets=baked_summary(model) or {},
        **provenance)
    manifest.save(os.path.join(out_dir, MANIFEST_NAME))
    return manifest
