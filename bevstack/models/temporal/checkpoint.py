"""Load a single-frame checkpoint into a temporal model and list what is newly initialised.

The temporal model nests the single-frame parts one level deeper (``bev_encoder.X`` ->
``bev_encoder.spatial.X``, ``heads.motion.X`` -> ``heads.motion.base.X``); a checkpoint key
missing from the model is mapped to the one model key it becomes by inserting one path
component.  The fusion, the observation GRU etc. stay freshly initialised and are reported.
"""
from __future__ import annotations

import logging
from typing import Dict, List

import torch
import torch.nn as nn

__all__ = ['remap_single_frame_keys', 'load_single_frame_weights']

logger = logging.getLogger(__name__)


def remap_single_frame_keys(state: Dict[str, torch.Tensor], model_keys) -> Dict[str, torch.Tensor]:
    """Rename checkpoint keys absent from ``model_keys`` to the unique model key that equals
    them with one inserted path component; other keys are kept as they are."""
    model_keys = set(model_keys)
    candidates: Dict[str, List[str]] = {}
    for key in model_keys:
        parts = key.split('.')
        for i in range(len(parts) - 1):
            candidates.setdefault('.'.join(parts[:i] + parts[i + 1:]), []).append(key)
    out = {}
    for key, value in state.items():
        options = [] if key in model_keys else [m for m in candidates.get(key, []) if m not in state]
        out[options[0] if len(options) == 1 else key] = value
    return out


def load_single_frame_weights(model: nn.Module, ckpt: dict, source: str = '<checkpoint>') -> Dict[str, List[str]]:
    """Load ``ckpt`` (a checkpoint dict or a bare state dict) non-strictly after remapping; returns
    ``dict(newly_initialised=[...], unexpected=[...], mismatched=[...])`` and logs it."""
    state = ckpt.get('state_dict', ckpt)
    state = {k[len('module.'):] if k.startswith('module.') else k: v for k, v in state.items()}
    target = model.module if hasattr(model, 'module') else model
    model_sd = target.state_dict()
    state = remap_single_frame_keys(state, model_sd)
    mismatched = [f'{k}: checkpoint {tuple(v.shape)} vs model {tuple(model_sd[k].shape)}'
                  for k, v in state.items() if k in model_sd and v.shape != model_sd[k].shape]
    bad = {m.split(':')[0] for m in mismatched}
    result = target.load_state_dict({k: v for k, v in state.items() if k not in bad}, strict=False)
    report = dict(newly_initialised=sorted(set(result.missing_keys) | bad),
                  unexpected=sorted(result.unexpected_keys), mismatched=mismatched)
    logger.warning('loaded %s into %s: %d tensors newly initialised (%s), %d unexpected, %d shape mismatches',
                   source, type(target).__name__, len(report['newly_initialised']),
                   ', '.join(sorted({k.rsplit('.', 1)[0] for k in report['newly_initialised']})[:12]),
                   len(report['unexpected']), len(mismatched))
    return report
