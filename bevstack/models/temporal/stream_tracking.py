"""The tracker (``HistoryVelocity``) between a detection head's fixed-size ``decode`` and the heads that
read its tracks: shared by the eager ``decode_tensors`` of the temporal detector and the streaming ONNX
runtime (``bevstack.deploy``), where the tracker runs in Python between two graphs.

``track_decoded`` runs the tracker on the ``valid`` rows of ``boxes`` / ``scores`` / ``labels`` (B, K, ...)
(exactly what ``predict`` gives it: each box is tracked on its own) and scatters its outputs back to the
K rows: the boxes with their re-estimated velocities, ``track_past`` (B, K, k, 2) and its mask, and
``velocity_alternatives`` (B, K, n, 2) and its mask (zeros / False on the rows that are not kept).
"""
from __future__ import annotations

from typing import Dict, Sequence

import torch
import torch.nn as nn

__all__ = ['TRACK_KEYS', 'track_decoded', 'tracked_heads']

TRACK_KEYS = ('track_past', 'track_past_mask', 'velocity_alternatives', 'velocity_alternatives_mask')


def track_decoded(tracker: nn.Module, decoded: Dict[str, torch.Tensor], metas: Sequence[dict]) -> Dict[str, torch.Tensor]:
    """``decoded`` (B, K, ...) of one detection head -> ``boxes`` (B, K, 9) tracked and the TRACK_KEYS
    tensors (B, K, ...) of the tracker's outputs (see the module doc); samples in stream order."""
    valid = decoded['valid']
    parts = [dict(boxes=decoded['boxes'][i][valid[i]], scores=decoded['scores'][i][valid[i]],
                  labels=decoded['labels'][i][valid[i]]) for i in range(valid.shape[0])]
    parts = tracker(parts, metas)
    out = dict(boxes=decoded['boxes'].clone())
    for key in ('boxes',) + TRACK_KEYS:
        if key not in parts[0]:
            continue
        rows = parts[0][key]
        if key != 'boxes':
            out[key] = rows.new_zeros(*valid.shape, *rows.shape[1:])
        for i, part in enumerate(parts):  # over the B samples
            out[key][i][valid[i]] = part[key].to(out[key])
    return out


def tracked_heads(heads: Dict[str, nn.Module], order: Sequence[str]) -> list:
    """The heads (in ``order``) that read a tracked head's outputs, directly or through another head:
    they run after the tracker."""
    after: list = []
    for name in order:
        deps = getattr(heads[name], 'requires', ())
        if any(getattr(heads[d], 'tracker_context', None) is not None or d in after for d in deps):
            after.append(name)
    return after
