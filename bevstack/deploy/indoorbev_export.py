"""ONNX export of the IndoorBEV model (``LidarMaskBEVDetector``): one LiDAR scan in, the decoded masks out.

The graph takes a fixed-capacity scan ``points`` (B, N_max, 4) (x, y, z, intensity in the LiDAR frame)
and ``num_points`` (B,) int64: the first ``num_points[b]`` rows of sample b are the scan, the rest is
padding (a count rather than a mask: a driver fills a buffer from the front; the predictor does so).
It returns ``LidarMaskBEVDetector.decode_tensors``: per query ``scores``, ``labels``, ``keep``, ``boxes``
(B, Q, 7), ``mask_probs`` (B, Q, H, W) and the ``panoptic`` map (B, H, W), so only cutting the ``keep``
rows is left (``indoorbev_predictor``). The encoder's cluster maxima are ONNX ``ScatterElements`` with
``reduction='max'`` / ``'min'``, which exist from opset 18 (DEFAULT_OPSET here).
"""
from __future__ import annotations

import os
from typing import Dict, Optional, Tuple

import torch
import torch.nn as nn

from .indoorbev_predictor import INDOORBEV_KIND, POINT_OUTPUTS, IndoorBEVOnnxPredictor
from .manifest import MANIFEST_NAME, ExportManifest
from .onnx_export import ExportError, _spec, _trace_export, max_abs_diff
from .runtime import ort_session, require

__all__ = ['POINT_INPUTS', 'POINT_OUTPUTS', 'INDOORBEV_KIND', 'INDOORBEV_OPSET', 'DEFAULT_MAX_POINTS',
           'is_point_model', 'PointsExportWrapper', 'export_indoorbev', 'point_sample', 'export_cli', 'KINDS']

POINT_INPUTS = ('points', 'num_points')
INDOORBEV_OPSET = 18  # ScatterElements reduction max / min (onnx.ai Operators.md, ScatterElements-18)
DEFAULT_MAX_POINTS = 32768  # the indoor world's scans have 20k rays; config key deploy.max_points overrides


def is_point_model(model: nn.Module) -> bool:
    """A model whose input is a LiDAR scan with a fixed-capacity form (``LidarMaskBEVDetector``)."""
    return hasattr(model, 'decode_tensors') and hasattr(getattr(model, 'point_encoder', None), 'forward_padded')


class PointsExportWrapper(nn.Module):
    """(points, num_points) -> the ``decode_tensors`` outputs in ``POINT_OUTPUTS`` order."""

    def __init__(self, model: nn.Module):
        super().__init__()
        if not is_point_model(model):
            raise ExportError(f'{type(model).__name__} has no point_encoder.forward_padded / decode_tensors: '
                              f'only LidarMaskBEVDetector exports through deploy.indoorbev_export')
        self.model = model

    def forward(self, points: torch.Tensor, num_points: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        out = self.model.decode_tensors(dict(points=points, num_points=num_points))
        return tuple(out[k] for k in POINT_OUTPUTS)


def encoder_spec(model: nn.Module, n_max: int) -> dict:
    """What the predictor needs to drop and pad a scan as the encoder reads it and to split the outputs as the
    head does (its pieces' size in cells, whether mask AP's instance set comes too; export.json ``extra``)."""
    enc = model.point_encoder
    return dict(max_points=int(n_max), point_cloud_range=list(enc.pc_range), voxel_size=list(enc.voxel_size),
                z_bins=int(enc.z_bins), grid=list(enc.grid), min_piece_cells=int(model.head.piece_cells(enc.grid)),
                instance_set=bool(model.head.instance_set))


def point_sample(model: nn.Module, batch: int = 1, n_max: int = DEFAULT_MAX_POINTS, seed: int = 0) -> dict:
    """A random scan per sample inside the encoder's range (3/4 of ``n_max`` rows filled, so the graph
    sees padding) with 5% of the rows outside it (dropped points)."""
    x0, y0, z0, x1, y1, z1 = model.point_encoder.pc_range
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor([x0, y0, z0, 0.0]), torch.tensor([x1, y1, z1, 255.0])
    points = lo + torch.rand(batch, n_max, 4, generator=g) * (hi - lo)
    points[:, ::20, 2] = z1 + 1.0  # above the range: the encoder drops them
    count = torch.full((batch,), (3 * n_max) // 4, dtype=torch.long)
    return dict(points=points, num_points=count)


def check_point_parity(path: str, wrapper: nn.Module, inputs, atol: float = 1e-4) -> Dict[str, float]:
    """max |ORT - eager| per output (bool / integer outputs: differing elements); ExportError beyond ``atol``."""
    with torch.no_grad():
        eager = [t.numpy() for t in wrapper(*inputs)]
    got = ort_session(path).run(list(POINT_OUTPUTS), {n: t.numpy() for n, t in zip(POINT_INPUTS, inputs)})
    diffs = {n: max_abs_diff(g, e) for n, g, e in zip(POINT_OUTPUTS, got, eager)}
    bad = {n: d for n, d in diffs.items() if d > atol}
    if bad:
        raise ExportError(f'{path}: onnxruntime differs from eager on the export sample beyond {atol}: {bad} '
                          f'(bool / integer outputs: count of differing elements)')
    return diffs


def export_indoorbev(model: nn.Module, sample: Dict[str, torch.Tensor], out_dir: str, opset: Optional[int] = None,
                     dynamic_batch: bool = False, verify: bool = True, **provenance) -> ExportManifest:
    """``model`` (eval) traced on ``sample`` (points (B, N_max, 4), num_points (B,)) -> ``out_dir/model.onnx``
    + ``export.json`` (kind ``indoorbev``; ``extra['indoorbev']``: N_max and the encoder's cell rule)."""
    opset = INDOORBEV_OPSET if opset is None else int(opset)
    if opset < INDOORBEV_OPSET:  # below 18 ScatterElements has only none / add / mul
        raise ExportError(f'--opset {opset}: the IndoorBEV point encoder (point_encoder, '
                          f'AxisFusionPCCN.forward_padded) '
                          f"needs ONNX ScatterElements with reduction='max' / 'min' (scatter_reduce amax / amin), "
                          f'which exist from opset {INDOORBEV_OPSET}; export with --opset {INDOORBEV_OPSET} or higher')
    provenance.pop('tracker', None)
    onnx = require('onnx')
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, 'model.onnx')
    model.eval()
    wrapper = PointsExportWrapper(model).eval()
    inputs = (sample['points'].float().contiguous(), sample['num_points'].long().contiguous())
    with torch.no_grad():
        outputs = wrapper(*inputs)
    names = list(POINT_OUTPUTS)
    dynamic_axes = {n: {0: 'B'} for n in list(POINT_INPUTS) + names} if dynamic_batch else None
    _trace_export(wrapper, inputs, path, POINT_INPUTS, names, opset, dynamic_axes)
    onnx.checker.check_model(path)
    extra = dict(provenance.pop('extra', None) or {})
    extra[INDOORBEV_KIND] = encoder_spec(model, inputs[0].shape[1])
    manifest = ExportManifest(
        kind=INDOORBEV_KIND, opset=opset, dynamic_batch=dynamic_batch,
        inputs={n: _spec(t, dynamic_batch) for n, t in zip(POINT_INPUTS, inputs)},
        outputs={n: _spec(t, dynamic_batch) for n, t in zip(names, outputs)},
        torch_version=torch.__version__, onnx_version=onnx.__version__,
        exporter='torch.onnx.export(dynamo=False) (TorchScript tracer)', extra=extra, **provenance)
    if verify:
        manifest.parity = check_point_parity(path, wrapper, inputs)
    manifest.save(os.path.join(out_dir, MANIFEST_NAME))
    return manifest


def export_cli(cfg, model: nn.Module, args, **provenance) -> ExportManifest:
    """tools/export.py's IndoorBEV family (families.py): the scan sample and the export. N_max: the config's
    ``deploy.max_points`` (``--cfg-options +deploy.max_points=N``), else 32768."""
    camera = getattr(args, 'hit_sets', None) or getattr(args, 'img_size', None)
    if camera or getattr(args, 'hit_margin', None) is not None:
        raise ExportError('--hit-sets / --hit-margin / --img-size are camera-model options; an IndoorBEV (LiDAR) '
                          'model takes none of them (its N_max: --cfg-options +deploy.max_points=N)')
    n_max = int(((cfg.to_dict().get('deploy') or {}).get('max_points')) or DEFAULT_MAX_POINTS)
    sample = point_sample(model, args.batch, n_max)
    return export_indoorbev(model, sample, args.out, args.opset, args.dynamic_batch, **provenance)


KINDS = {INDOORBEV_KIND: IndoorBEVOnnxPredictor}
