"""Which modules of a model keep a streaming cache, and clearing it.

A module streams when it has ``reset_cache`` and ``stream_history`` (``TemporalBEVEncoder``) or sets
``streams = True`` (``deploy.StreamingOnnxPredictor``); the
engine's scene-ordered loader for such a model is ``bevstack.engine.data.build_streaming_loader``.
"""
from __future__ import annotations

from typing import Sequence

import torch.nn as nn

__all__ = ['is_streaming_model', 'reset_streaming']


def _streaming_modules(model: nn.Module) -> Sequence[nn.Module]:
    target = model.module if hasattr(model, 'module') else model
    return [m for m in target.modules()
            if hasattr(m, 'reset_cache') and (hasattr(m, 'stream_history') or getattr(m, 'streams', False))]


def is_streaming_model(model: nn.Module) -> bool:
    """True when the model keeps a streaming cache (its loader must follow scene order)."""
    return bool(_streaming_modules(model))


def reset_streaming(model: nn.Module) -> None:
    """Clear every streaming cache of ``model`` (call before an inference pass)."""
    for module in _streaming_modules(model):
        module.reset_cache()
