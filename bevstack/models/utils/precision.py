"""Reduced precision for conv stacks: bfloat16 autocast for the image backbone + neck and the dense heads.

bfloat16 keeps fp32's exponent range, so it needs no loss scaling; on a CPU with native bf16
kernels (AVX512-BF16 or AMX, oneDNN) convolutions run faster (docs/benchmarks.md). Where the
device has no native bf16 the context falls back to fp32 (with one log line), never to a slow path.
"""
from __future__ import annotations

import contextlib
import logging
from typing import Optional

import torch

__all__ = ['PRECISIONS', 'bf16_native', 'conv_autocast']

logger = logging.getLogger(__name__)
PRECISIONS = (None, 'fp32', 'bf16')  # img_precision, CenterDetHead.conv_precision
_warned: set = set()


def bf16_native(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 convolutions natively."""
    if device.type == 'cuda':
        return torch.cuda.is_bf16_supported()
    if device.type == 'cpu':
        is_bf16 = getattr(torch.cpu, '_is_avx512_bf16_supported', lambda: False)
        is_amx = getattr(torch.cpu, '_is_amx_tile_supported', lambda: False)
        return torch.backends.mkldnn.is_available() and (is_bf16() or is_amx())
    return False


def conv_autocast(precision: Optional[str], device: torch.device, option: str, part: str):
    """bf16 autocast for a conv stack when asked for (``precision='bf16'``) and native, else none.

    ``option`` names the config key in errors, ``part`` the module in the one-time fp32 warning.
    """
    if precision in (None, 'fp32'):
        return contextlib.nullcontext()
    if precision != 'bf16':
        raise ValueError(f"{option} must be one of {PRECISIONS}, got {precision!r}")
    if not bf16_native(device):
        if (device.type, option) not in _warned:
            _warned.add((device.type, option))
            logger.warning(f"{option}='bf16': this {device.type} has no native bfloat16 kernels "
                           f"(AVX512-BF16/AMX or a bf16 GPU); {part} will run in fp32")
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)

