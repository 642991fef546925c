"""Trace a model's tensor-only path to ONNX (``torch.onnx.export``, the TorchScript exporter).

The graph takes ``img`` (B, N_cam, 3, H, W) and ``ego2img`` (B, N_cam, 4, 4) and returns the heads'
fixed-size ``decode`` outputs (``MultiTaskBEVDetector.decode_tensors``). The TorchScript exporter
(``dynamo=False``) is used: the dynamo exporter needs ``onnxscript``, which the deploy extra does not
install. An operator the exporter cannot convert is reported with the module that called it.
"""
from __future__ import annotations

import os
import re
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn
from torch.overrides import TorchFunctionMode

from ..errors import BevstackError
from .manifest import MANIFEST_NAME, ExportManifest
from .runtime import ort_session, require
from .static_hits import HIT_OVERFLOW, baked_summary, collect_overflow

__all__ = ['ExportError', 'ExportWrapper', 'export_single_frame', 'locate_operator', 'max_abs_diff']

DEFAULT_OPSET = 17
INPUT_NAMES = ('img', 'ego2img')


class ExportError(BevstackError, RuntimeError):
    """The model cannot be exported (names the operator and the module path) or does not match eager."""


class ExportWrapper(nn.Module):
    """(img, ego2img) -> the tuple of ``decode_tensors`` outputs in ``output_names`` order."""

    def __init__(self, model: nn.Module):
        super().__init__()
        if not hasattr(model, 'decode_tensors'):
            raise ExportError(f'{type(model).__name__} has no decode_tensors(batch): only MultiTaskBEVDetector '
                              f'models export (docs/deployment.md)')
        if hasattr(getattr(model, 'bev_encoder', None), 'stream_history'):
            raise ExportError(f'{type(model).__name__} streams: export it with deploy.stream_export.export_streaming '
                              f'(export_model does for such a model)')
        self.model = model
        self.output_names: List[str] = []

    def forward(self, img: torch.Tensor, ego2img: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        return ordered_outputs(self, self.model.decode_tensors(dict(img=img, ego2img=ego2img)))


def ordered_outputs(wrapper: nn.Module, out: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, ...]:
    """A wrapper's outputs as a tuple in its ``output_names`` order (fixed by the first call), with
    the baked hit sets' overflow count added where the model has any (0: exact)."""
    over = collect_overflow(wrapper.model)
    if over is not None:
        out[HIT_OVERFLOW] = over
    if not wrapper.output_names:
        wrapper.output_names = list(out)
    return tuple(out[k] for k in wrapper.output_names)


class _OperatorFinder(TorchFunctionMode):
    """Records the module path of every torch call whose name contains ``op`` (lower case)."""

    def __init__(self, op: str, stack: List[str], names: Optional[dict] = None):
        super().__init__()
        self.op, self.stack, self.names, self.hits = op, stack, names or {}, []

    def _caller(self) -> List[str]:
        """The innermost module whose method (forward or not) made the call, else the running forward."""
        frame = sys._getframe(2)
        while frame is not None:
            owner = frame.f_locals.get('self')
            if isinstance(owner, nn.Module) and owner in self.names:
                return [self.names[owner]]
            frame = frame.f_back
        return self.stack[-1:]

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, '__name__', str(func)).lower()
        flat = name.replace('_', '')
        # the call itself, or the torch function around it (F.affine_grid -> aten::affine_grid_generator:
        # a mode does not see the calls made inside a torch function)
        if self.op in flat or (len(flat) >= 6 and flat in self.op):
            hit = (name, self._caller())
            if hit not in self.hits:
                self.hits.append(hit)
        return func(*args, **(kwargs or {}))


def locate_operator(module: nn.Module, inputs: Sequence[torch.Tensor], op: str) -> List[str]:
    """``'path (Type) calls torch.name'`` for every call of an operator named like ``op`` in a forward."""
    names = {m: n for n, m in module.named_modules()}
    stack: List[str] = []

    def enter(mod, args) -> None:
        stack.append(names[mod])

    def leave(mod, args, out) -> None:  # returns None: the module's output stays as it is
        stack.pop()

    hooks = [m.register_forward_pre_hook(enter) for m in names] + [m.register_forward_hook(leave) for m in names]
    finder = _OperatorFinder(op.lower().replace('_', ''), stack, names)
    try:
        with torch.no_grad(), finder:
            module(*inputs)
    finally:
        for h in hooks:
            h.remove()
    types = {n: type(m).__name__ for m, n in names.items()}
    out = []
    for func, path in finder.hits:
        where = path[0] if path else ''
        out.append(f"{where.removeprefix('model.') or '<model>'} ({types.get(where, '?')}) calls torch.{func}")
    return out


def _operator_of(message: str) -> Optional[str]:
    """The operator an exporter error names ('aten::foo', 'operator Sort', ...)."""
    found = re.search(r"operator '?(?:aten::)?([A-Za-z_0-9]+)", message) or re.search(r'aten::([A-Za-z_0-9]+)', message)
    return found.group(1) if found else None


def max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return float('inf')
    if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer):
        return float((a != b).sum())  # integer outputs: the count of differing elements
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64)).max()) if a.size else 0.0


def _spec(t: torch.Tensor, dynamic: bool) -> dict:
    shape = list(t.shape)
    return dict(shape=['B'] + shape[1:] if dynamic else shape, dtype=str(t.dtype).replace('torch.', ''))


def _trace_export(wrapper: nn.Module, inputs: Tuple[torch.Tensor, ...], path: str, input_names, output_names,
                  opset: int, dynamic_axes: Optional[dict]) -> None:
    try:
        with torch.no_grad():
            torch.onnx.export(wrapper, inputs, path, input_names=list(input_names), output_names=list(output_names),
                              opset_version=opset, dynamic_axes=dynamic_axes, dynamo=False, do_constant_folding=True)
    except Exception as err:  # the exporter raises several types; name the operator and where it is called
        op = _operator_of(str(err))
        where = locate_operator(wrapper, inputs, op) if op else []
        raise ExportError(f'cannot export to ONNX opset {opset}: {type(err).__name__}: {str(err).splitlines()[0]}'
                          + (f'\n  operator {op!r} is called by: ' + '; '.join(where) if where else '')
                          + '\n  (docs/deployment.md lists what each model family needs)') from err
    finally:
        wrapper.eval()  # torch.onnx.export restores the wrapper's own (training) flag on the model


def check_parity(path: str, wrapper: nn.Module, inputs: Tuple[torch.Tensor, ...], input_names,
                 output_names, atol: float = 1e-4) -> Dict[str, float]:
    """Run the file with onnxruntime on ``inputs``; max |ORT - eager| per output; ExportError above ``atol``
    (a shape or branch the trace froze: the graph does not compute what the model does)."""
    from .predictor import align_near_ties
    with torch.no_grad():
        eager = dict(zip(output_names, wrapper(*inputs)))
    got = ort_session(path).run(list(output_names), {n: t.numpy() for n, t in zip(input_names, inputs)})
    got = dict(zip(output_names, (torch.from_numpy(g) for g in got)))
    if {'scores', 'labels', 'boxes'} <= set(got):  # two near-equal scores may rank either way
        got, _ = align_near_ties(eager, got)
    diffs = {n: max_abs_diff(got[n].numpy(), eager[n].numpy()) for n in output_names}
    bad = {n: d for n, d in diffs.items() if d > atol}
    if bad:
        raise ExportError(f'{path}: onnxruntime differs from eager on the export sample beyond {atol}: {bad} '
                          f'(integer outputs: count of differing elements); a data-dependent branch or size '
                          f'was frozen by the trace')
    return diffs


def export_single_frame(model: nn.Module, sample: Dict[str, torch.Tensor], out_dir: str, opset: Optional[int] = None,
                        dynamic_batch: bool = False, verify: bool = True, **provenance) -> ExportManifest:
    """A single-frame ``model`` (prepared) traced on ``sample`` -> ``out_dir/model.onnx`` + ``export.json``."""
    opset = DEFAULT_OPSET if opset is None else opset
    provenance.pop('tracker', None)  # a single-frame model has none
    onnx = require('onnx')
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, 'model.onnx')
    wrapper = ExportWrapper(model).eval()
    inputs = tuple(sample[k].float().contiguous() for k in INPUT_NAMES)
    with torch.no_grad():
        outputs = wrapper(*inputs)
    names = wrapper.output_names
    dynamic_axes = {n: {0: 'B'} for n in list(INPUT_NAMES) + names} if dynamic_batch else None
    _trace_export(wrapper, inputs, path, INPUT_NAMES, names, opset, dynamic_axes)
    onnx.checker.check_model(path)
    manifest = ExportManifest(
        kind='single_frame', opset=opset, dynamic_batch=dynamic_batch,
        inputs={n: _spec(t, dynamic_batch) for n, t in zip(INPUT_NAMES, inputs)},
        outputs={n: _spec(t, dynamic_batch) for n, t in zip(names, outputs)},
        torch_version=torch.__version__, onnx_version=onnx.__version__,
        exporter='torch.onnx.export(dynamo=False) (TorchScript tracer)', hit_sets=baked_summary(model) or {},
        **provenance)
    if verify:
        manifest.parity = check_parity(path, wrapper, inputs, INPUT_NAMES, names)
    manifest.save(os.path.join(out_dir, MANIFEST_NAME))
    return manifest
