"""Put a model in its exportable form: eval mode, fp32, static shapes (same results as eager)."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
import torch.nn as nn

from .static_hits import DEFAULT_MARGIN, bake_hit_sets

__all__ = ['prepare_for_export']


def prepare_for_export(model: nn.Module, calibrations: Optional[torch.Tensor] = None,
                       img_hw: Optional[Sequence[int]] = None, margin: float = DEFAULT_MARGIN) -> nn.Module:
    """In place: eval mode; fp32 everywhere (bf16 autocast off: ONNX graphs carry fixed dtypes); the
    spatial cross-attention in a static-shape form (the eager ``gather_hits`` size is the data-dependent
    hit count, which a traced graph would freeze):

    - with ``calibrations`` ((S, N_cam, 4, 4) ego2img of the deployed rig, images of ``img_hw``): each
      camera samples only the queries it can see, fixed sets baked from them (``static_hits.bake_hit_sets``,
      grown by ``margin``); the graph returns ``hit_overflow`` and the predictors refuse an input whose
      hits leave the sets;
    - without: every query is sampled and masked (``gather_hits=False``), for any calibration.

    Outputs equal eager fp32 either way."""
    model.eval()
    for module in model.modules():
        if hasattr(module, 'img_precision'):
            module.img_precision = None
        if hasattr(module, 'conv_precision'):
            module.conv_precision = None
        if hasattr(module, 'gather_hits'):
            module.gather_hits = False
    if calibrations is not None:
        if img_hw is None:
            raise ValueError('prepare_for_export: calibrations need img_hw, the (H, W) of the images they are for')
        bake_hit_sets(model, calibrations, img_hw, margin)
    return model
