"""Reduced precision for conv stacks: bfloat16 autocast for the image backbone + neck and the dense heads.

bfloat16 keeps fp32's exponent range, so it needs no loss scaling; on a CPU with native bf16
kernels (AVX512-BF16 or AMX, oneDNN) convolutions run faster (docs/benchmarks.md). Where the
device has no native bf16 the context falls back to fp32 (with one log line), never to a slow path.
"""
from __future__ import annotations

import contextlib
import logging
import os
from typing import Optional

import torch

__all__ = ['PRECISIONS', 'bf16_native', 'conv_autocast', 'cpu_class']

logger = logging.getLogger(__name__)
PRECISIONS = (None, 'fp32', 'bf16')  # img_precision, CenterDetHead.conv_precision
_warned: set = set()


def _onednn_isa_allows_bf16() -> bool:
    """False where ``ONEDNN_MAX_CPU_ISA`` caps oneDNN below the bf16 ISAs (e.g. AVX2 emulation)."""
    isa = os.environ.get('ONEDNN_MAX_CPU_ISA', 'ALL').upper()
    return isa == 'ALL' or any(tag in isa for tag in ('BF16', 'AMX', 'FP16'))


def _cpu_flags() -> tuple:
    is_bf16 = getattr(torch.cpu, '_is_avx512_bf16_supported', lambda: False)()
    is_amx = getattr(torch.cpu, '_is_amx_tile_supported', lambda: False)()
    is_512 = getattr(torch.cpu, '_is_avx512_supported', lambda: False)()
    return is_512, is_bf16, is_amx


def bf16_native(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 convolutions natively."""
    if device.type == 'cuda':
        return torch.cuda.is_bf16_supported()
    if device.type == 'cpu':
        _, is_bf16, is_amx = _cpu_flags()
        return torch.backends.mkldnn.is_available() and (is_bf16 or is_amx) and _onednn_isa_allows_bf16()
    return False


def cpu_class() -> str:
    """The CPU's kernel class as the kernels see it: 'amx_bf16', 'avx512_bf16', 'avx512f', 'avx2' or
    torch's capability name; ', emulated' when ``ATEN_CPU_CAPABILITY`` / ``ONEDNN_MAX_CPU_ISA`` cap a
    bigger CPU (the way docs/benchmarks.md measures the AVX2 class on an AVX-512 host)."""
    is_512, is_bf16, is_amx = _cpu_flags()
    hw = 'amx_bf16' if is_amx else 'avx512_bf16' if is_bf16 else 'avx512f' if is_512 else None
    aten = torch.backends.cpu.get_cpu_capability().lower()  # honours ATEN_CPU_CAPABILITY
    if hw is None:
        return aten
    if aten.startswith('avx512') and _onednn_isa_allows_bf16():
        return hw
    capped = 'avx2' if aten == 'avx2' or not aten.startswith('avx512') else 'avx512f'
    return f'{capped} (emulated on {hw})'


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

