"""``--backend {torch,onnxruntime}`` of tools/test.py and tools/benchmark.py: what runs ``predict``."""
from __future__ import annotations

from typing import Optional

import torch.nn as nn

from ..errors import UsageError

__all__ = ['BACKENDS', 'add_backend_args', 'select_backend']

BACKENDS = ('torch', 'onnxruntime')


def add_backend_args(parser) -> None:
    parser.add_argument('--backend', choices=BACKENDS, default='torch',
                        help='torch: the eager model; onnxruntime: the exported --onnx file (CPU provider)')
    parser.add_argument('--onnx', metavar='PATH', help='model.onnx written by tools/export.py (its export.json beside it)')


def select_backend(backend: str, model: nn.Module, onnx_path: Optional[str] = None,
                   threads: Optional[int] = None) -> nn.Module:
    """The eager ``model`` or an onnxruntime predictor of ``onnx_path`` (same ``predict`` output)."""
    if backend == 'torch':
        return model
    if backend != 'onnxruntime':
        raise UsageError(f'--backend must be one of {BACKENDS}, got {backend!r}')
    if not onnx_path:
        raise UsageError('--backend onnxruntime needs --onnx DIR/model.onnx (write it with tools/export.py CONFIG CKPT '
                         '--out DIR)')
    from .dispatch import open_predictor
    return open_predictor(onnx_path, threads=threads)
