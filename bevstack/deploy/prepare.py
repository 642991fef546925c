"""Put a model in its exportable form: eval mode, fp32, static shapes (same results as eager)."""
from __future__ import annotations

import torch.nn as nn

__all__ = ['prepare_for_export']


def prepare_for_export(model: nn.Module) -> nn.Module:
    """In place: eval mode; fp32 everywhere (bf16 autocast off: ONNX graphs carry fixed dtypes); the
    spatial cross-attention samples every query masked (``gather_hits=False``: the gathered form's
    size is the data-dependent hit count, which a traced graph would freeze). Outputs equal eager fp32."""
    model.eval()
    for module in model.modules():
        if hasattr(module, 'img_precision'):
            module.img_precision = None
        if hasattr(module, 'conv_precision'):
            module.conv_precision = None
        if hasattr(module, 'gather_hits'):
            module.gather_hits = False
    return model
