"""TemporalMultiTaskBEVDetector: MultiTaskBEVDetector whose BEV is fused with the aligned history.

With a clip batch (``hist_img`` from ``datasets.clips.ClipDataset``) the history BEVs are
recomputed from the history images; without one, in eval mode, they come from the encoder's
streaming cache.  The heads see the fused BEV (the detection head's velocity regression
included) and ``batch['temporal']`` = ``dict(hist_valid (B, k), prev2cur (B, k, 4, 4), hist_raw (B, k, C,
H, W) unwarped)`` for heads that read the past (``TemporalGRUMotionHead`` samples ``hist_raw`` at
positions moved with ``prev2cur``); ``hist_bev`` (the densely aligned history) is added only when a
head sets ``reads_aligned_history = True``; ``flow`` (B, 2, H, W) when the encoder has a motion module.
``history_velocity`` (a TRACKERS entry, e.g. ``dict(type='HistoryVelocity')``): when streaming, the
boxes of every head with a ``tracker_context`` (the detection heads: ``'det'``) are tracked over the
previous frames' boxes, and their re-estimated velocities and tracked past are written back under that
context prefix before the heads that require it (the motion head) read them.
"""
from __future__ import annotations

from typing import Dict, List, Optional

import torch

from ...registry import DETECTORS, TRACKERS
from ..detectors.multitask_bev import MultiTaskBEVDetector
from .stream_tracking import track_decoded, tracked_heads
from .temporal_encoder import History

__all__ = ['TemporalMultiTaskBEVDetector']



def _metas_matrix(metas, key: str, device) -> torch.Tensor:
    """(B, 4, 4) float64 from ``metas[i][key]`` (identity for an absent ``bev_aug``)."""
    mats = []
    for meta in metas:
        if key not in meta and key != 'bev_aug':
            raise KeyError(f"TemporalMultiTaskBEVDetector: meta of {meta.get('sample_token')} has no '{key}'")
        mats.append(torch.as_tensor(meta.get(key, torch.eye(4)), dtype=torch.float64).reshape(4, 4))
    return torch.stack(mats).to(device)


@DETECTORS.register_module()
class TemporalMultiTaskBEVDetector(MultiTaskBEVDetector):
    """Same heads and outputs as MultiTaskBEVDetector; ``bev_encoder`` must be a TemporalBEVEncoder."""

    def __init__(self, *args, history_grad: bool = False, history_velocity: Optional[dict] = None, **kwargs):
        super().__init__(*args, **kwargs)
        if not all(hasattr(self.bev_encoder, a) for a in ('align', 'fuse', 'stream_history')):
            raise TypeError(f'TemporalMultiTaskBEVDetector needs bev_encoder=dict(type="TemporalBEVEncoder", '
                            f'...), got {type(self.bev_encoder).__name__}')
        self.history_grad = history_grad  # backpropagate through the history frames (k x the cost)
        self.history_velocity = TRACKERS.build(history_velocity) if history_velocity else None

    def spatial_bev(self, batch: dict) -> torch.Tensor:
        """The single-frame BEV of ``batch['img']`` (B, C, H, W)."""
        return super().extract_bev(batch)

    def _clip_history(self, batch: dict, cur: torch.Tensor) -> History:
        """Spatial BEVs of the valid history frames of a clip batch (values projected by the fusion)."""
        img, valid = batch['hist_img'], batch['hist_valid'].to(cur.device).bool()  # (B, k, N, 3, H, W), (B, k)
        hist = cur.new_zeros(*valid.shape, *cur.shape[1:])
        if valid.any():
            metas = batch.get('metas')
            sub = dict(img=img[valid], ego2img=batch['hist_ego2img'][valid],
                       metas=[metas[0]] * int(valid.sum()) if metas else None)
            with torch.set_grad_enabled(self.history_grad and torch.is_grad_enabled()):
                hist[valid] = self.spatial_bev(sub).to(hist.dtype)
        return History(hist, batch['hist_ego2global'].to(cur.device), batch['hist_bev_aug'].to(cur.device), valid,
                       None, None)

    def extract_bev(self, batch: dict) -> torch.Tensor:
        """Fused BEV (B, C, H, W); also writes ``batch['temporal']`` (see module doc)."""
        # channel-first contiguous (a no-op for QuantifyBEVEncoder): the cache, the fusion and the cost
        # volume read it, and stacking strided cached frames is much slower than contiguous ones
        cur = self.spatial_bev(batch).contiguous()  # (B, C, H, W)
        metas = batch.get('metas')
        if not metas and 'stream_state' not in batch:
            raise KeyError('TemporalMultiTaskBEVDetector needs batch["metas"] (ego2global, scene_token, timestamp)')
        if 'stream_state' in batch:  # the history as explicit tensors (the streaming ONNX graph's inputs)
            return self._fuse(batch, cur, *self._given_history(batch['stream_state'], cur))
        if 'hist_img' in batch:
            past = self._clip_history(batch, cur)
        elif not self.training:
            past = self.bev_encoder.stream_history(cur, metas)
        else:
            raise KeyError('TemporalMultiTaskBEVDetector in training needs clip batches (hist_img, hist_valid, '
                           'hist_ego2global, ...): wrap the dataset in dict(type="ClipDataset", dataset=...)')
        prev2cur = self.bev_encoder.relative_poses(past.ego2global, past.bev_aug,
                                                   _metas_matrix(metas, 'ego2global', cur.device),
                                                   _metas_matrix(metas, 'bev_aug', cur.device))
        return self._fuse(batch, cur, past, prev2cur)

    def _given_history(self, state: dict, cur: torch.Tensor):
        """``batch['stream_state']`` = dict(hist_bev (B, k, C, H, W), prev2cur (B, k, 4, 4) float64,
        hist_valid (B, k), hist_values (B, k, Cv, H, W) for a folding fusion) -> (History, prev2cur);
        the current frame's values are projected here (the state the caller carries to the next frame)."""
        missing = [k for k in ('hist_bev', 'prev2cur', 'hist_valid') if k not in state]
        if missing:
            raise KeyError(f"TemporalMultiTaskBEVDetector: batch['stream_state'] lacks {missing} "
                           f'(keys: {sorted(state)}); docs/deployment.md lists the streaming state')
        cur_values = self.bev_encoder.fusion.project_frames(cur) if self.bev_encoder.folds_alignment else None
        past = History(state['hist_bev'], None, None, state['hist_valid'].bool(), state.get('hist_values'), cur_values)
        return past, state['prev2cur']

    def _fuse(self, batch: dict, cur: torch.Tensor, past: History, prev2cur: torch.Tensor) -> torch.Tensor:
        fused, aligned, flow = self.bev_encoder.fuse_history(cur, past.bev, prev2cur, past.valid, past.values,
                                                             need_aligned=self.reads_aligned_history,
                                                             cur_values=past.cur_values)
        batch['temporal'] = dict(hist_valid=past.valid, prev2cur=prev2cur, hist_raw=past.bev)
        if 'stream_state' in batch:  # this frame's state, for the next frame
            batch['temporal'].update(cur_bev=cur, cur_values=past.cur_values)
        if flow is not None:
            batch['temporal']['flow'] = flow
        if aligned is not None:
            batch['temporal']['hist_bev'] = aligned
        return fused

    @property
    def reads_aligned_history(self) -> bool:
        """Whether a head reads ``batch['temporal']['hist_bev']`` (the dense warp is skipped otherwise)."""
        return any(getattr(h, 'reads_aligned_history', False) for h in self.heads.values())

    def refine_predictions(self, name: str, parts: List[dict], batch: dict, context: dict) -> List[dict]:
        """Streaming only (a clip batch has no past detections): the boxes of a head whose
        ``tracker_context`` is a prefix P go through ``history_velocity``; their velocities are written
        back to ``context[P.boxes]`` (at ``P.keep``), and the tracked past centres (``P.track_past``,
        ``P.track_past_mask``: per sample (K, k, 2) and (K, k) over the kept boxes) and the runner-up
        velocities (``P.velocity_alternatives`` (K, n, 2) and its mask) join the context."""
        prefix = getattr(self.heads[name], 'tracker_context', None)
        if prefix is None or self.history_velocity is None or 'hist_img' in batch:
            return parts
        parts = self.history_velocity(parts, batch['metas'])
        for keys in (('track_past', 'track_past_mask'), ('velocity_alternatives', 'velocity_alternatives_mask')):
            found = {k: [part.pop(k, None) for part in parts] for k in keys}  # out of the outputs
            if all(v is not None for vals in found.values() for v in vals):
                context.update({f'{prefix}.{k}': vals for k, vals in found.items()})
        if f'{prefix}.boxes' in context and f'{prefix}.keep' in context:
            boxes = context[f'{prefix}.boxes'].clone()  # (B, H*W, 9)
            for i, (part, cells) in enumerate(zip(parts, context[f'{prefix}.keep'])):
                boxes[i, cells, 7:9] = part['boxes'][:, 7:9].to(boxes)
            context[f'{prefix}.boxes'] = boxes
        return parts

    def decode_tensors(self, batch: dict) -> Dict[str, torch.Tensor]:
        """``MultiTaskBEVDetector.decode_tensors`` with the tracker between the heads when streaming:
        the tracked heads' boxes carry its velocities (``stream_tracking.track_decoded``), the heads
        after it read its tracks; ``predict`` equals the valid rows."""
        batch = dict(batch)
        bev, context = self.extract_bev(batch), {}
        if self.history_velocity is None or 'hist_img' in batch:  # no tracker, or a clip (no past detections)
            return self.decode_heads(bev, batch, self.head_order, context)
        after = self.after_tracker()
        out = self.decode_heads(bev, batch, [n for n in self.head_order if n not in after], context)
        self.apply_tracking(track_decoded(self.history_velocity, out, batch['metas']), out, context)
        out.update(self.decode_heads(bev, batch, after, context))
        return out

    def after_tracker(self) -> List[str]:
        """The heads that read the tracker's outputs (none without ``history_velocity``)."""
        return tracked_heads(self.heads, self.head_order) if self.history_velocity is not None else []

    @staticmethod
    def apply_tracking(tracked: Dict[str, torch.Tensor], out: Dict[str, torch.Tensor], context: dict,
                       prefix: str = 'det') -> None:
        """Write ``track_decoded``'s outputs: the tracked boxes into ``out`` and ``context[P.boxes]``
        (at ``P.index``), the tracks into ``context[P.track_past]`` etc. (as ``refine_predictions``)."""
        out['boxes'] = tracked['boxes']
        index = context[f'{prefix}.index']
        rows = index[..., None].expand(-1, -1, tracked['boxes'].shape[-1])
        context[f'{prefix}.boxes'] = context[f'{prefix}.boxes'].scatter(1, rows, tracked['boxes'].to(context[f'{prefix}.boxes']))
        context.update({f'{prefix}.{k}': v for k, v in tracked.items() if k != 'boxes'})

    # the batch is copied so that ``batch['temporal']`` never leaks into the caller's dict
    def loss(self, batch: dict) -> Dict[str, torch.Tensor]:
        return super().loss(dict(batch))

    def predict(self, batch: dict) -> List[dict]:
        return super().predict(dict(batch))

    def forward_tensor(self, batch: dict) -> Dict[str, object]:
        return super().forward_tensor(dict(batch))
