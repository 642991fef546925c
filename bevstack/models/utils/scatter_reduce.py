"""Row maxima / minima by index (``scatter_reduce`` amax / amin from a given table) that export to one
ONNX ``ScatterElements`` with ``reduction='max'`` / ``'min'`` (opset >= 18).

torch.onnx's own lowering of ``scatter_reduce`` (TorchScript exporter, symbolic_opset16) wraps the
scatter in an ``If`` on the table's rank; onnxruntime 1.32's shape inference then merges the branches'
ranks (1-D and N-D) and rejects the graph (``Concat ... axis must be in [-rank, rank-1]``). Same values
as ``Tensor.scatter_reduce(dim, index, src, reduce, include_self=True)``.
"""
from __future__ import annotations

import torch

__all__ = ['scatter_reduce_rows']

_ONNX_REDUCTION = {'amax': 'max', 'amin': 'min'}


class _ScatterReduce(torch.autograd.Function):
    @staticmethod
    def forward(ctx, table, index, src, reduce):  # noqa: D401
        return table.scatter_reduce(0, index, src, reduce=reduce)

    @staticmethod
    def symbolic(g, table, index, src, reduce):
        return g.op('ScatterElements', table, index, src, axis_i=0, reduction_s=_ONNX_REDUCTION[reduce])


def scatter_reduce_rows(table: torch.Tensor, index: torch.Tensor, src: torch.Tensor, reduce: str) -> torch.Tensor:
    """``table.scatter_reduce(0, index, src, reduce)`` (index and src of one shape, include_self=True);
    ``reduce``: 'amax' or 'amin'. Inference only (no gradient: the exported encoder form)."""
    if reduce not in _ONNX_REDUCTION:
        raise ValueError(f"scatter_reduce_rows: reduce must be one of {sorted(_ONNX_REDUCTION)}, got {reduce!r}")
    return _ScatterReduce.apply(table, index, src, reduce)
