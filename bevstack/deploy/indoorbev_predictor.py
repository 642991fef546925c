"""IndoorBEVOnnxPredictor: an exported ``LidarMaskBEVDetector`` under onnxruntime with the eager ``predict``.

A scan (N, >= 4) is first cut to the points the encoder keeps (finite, inside its range by its cell rule:
dropping them changes nothing), then padded to the export's N_max rows with ``num_points`` = its count.
A scan with more kept points than N_max cannot go in whole: ``overflow='error'`` raises
``PointCapacityError``, ``'crop'`` (the default) keeps an evenly strided N_max of them (every part of the
scan thinned alike, not its first rows) with a ``PointCapacityWarning``; both name the two numbers.
"""
from __future__ import annotations

import warnings
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from ..errors import BevstackError
from ..models.encoders.axis_fusion_pccn import cell_index
from ..models.heads.mask_query_decoder import split_decoded
from .graph_predictor import GraphPredictor
from .manifest import ExportManifest

INDOORBEV_KIND = 'indoorbev'  # export.json's kind of an IndoorBEV export
POINT_OUTPUTS = ('scores', 'labels', 'keep', 'boxes', 'mask_probs', 'panoptic')

__all__ = ['IndoorBEVOnnxPredictor', 'PointCapacityError', 'PointCapacityWarning', 'pad_scans', 'split_mask_outputs']

OVERFLOW_RULES = ('crop', 'error')


class PointCapacityError(BevstackError, ValueError):
    """A scan has more in-range points than the export's N_max (overflow='error')."""


class PointCapacityWarning(UserWarning):
    """A scan was thinned to the export's N_max points (overflow='crop')."""


def pad_scans(scans: Sequence[torch.Tensor], spec: dict, overflow: str = 'crop',
              source: str = 'the IndoorBEV export') -> Tuple[torch.Tensor, torch.Tensor]:
    """B scans (N_b, >= 4) -> points (B, N_max, 4) float32 and num_points (B,) int64 (``spec``: export.json
    ``extra['indoorbev']``: max_points and the encoder's cell rule)."""
    if overflow not in OVERFLOW_RULES:
        raise ValueError(f'pad_scans: overflow must be one of {OVERFLOW_RULES}, got {overflow!r}')
    n_max = int(spec['max_points'])
    points = torch.zeros(len(scans), n_max, 4)
    counts = torch.zeros(len(scans), dtype=torch.long)
    for b, scan in enumerate(scans):  # per scan (B is small); the points themselves are handled as arrays
        pts = torch.as_tensor(scan)[:, :4].float()
        ok = cell_index(pts[:, :3], spec['point_cloud_range'], spec['voxel_size'], spec['z_bins'], spec['grid'])[3]
        pts = pts[ok & torch.isfinite(pts[:, 3])]
        if len(pts) > n_max:
            msg = (f'{source}: scan {b} has {len(pts)} points inside the range, more than the {n_max} (N_max) '
                   f'the graph was exported for')
            if overflow == 'error':
                raise PointCapacityError(f'{msg}; export again with --cfg-options +deploy.max_points={len(pts)} '
                                         f"or pass overflow='crop'")
            warnings.warn(f'{msg}: kept an evenly strided {n_max} of them', PointCapacityWarning, stacklevel=3)
            pts = pts[torch.linspace(0, len(pts) - 1, n_max).round().long()]
        points[b, :len(pts)] = pts
        counts[b] = len(pts)
    return points, counts


def split_mask_outputs(out: Dict[str, torch.Tensor], metas: Optional[Sequence[dict]] = None,
                       spec: Optional[dict] = None) -> List[dict]:
    """Fixed-size outputs (``decode_tensors`` / the graph) -> the eager ``predict`` dicts (`split_decoded`, into
    pieces as ``spec``, export.json ``extra['indoorbev']``, says) with each scan's sample_token (a scan without
    points has scores 0, so no instance for mask AP). An export from before the pieces keeps whole segments and
    one from before ``instance_set`` returns the instance set."""
    spec = spec or {}
    parts = split_decoded(out, int(spec.get('min_piece_cells', 0)), spec.get('point_cloud_range'),
                          bool(spec.get('instance_set', True)))
    return [dict(sample_token=(metas[i] if metas else {}).get('sample_token'), **part) for i, part in enumerate(parts)]


class IndoorBEVOnnxPredictor(GraphPredictor):
    """``model.onnx`` (kind ``indoorbev``) + its export.json; ``predict(batch)`` (batch['points']: B scans)
    returns what ``LidarMaskBEVDetector.predict`` does. A graph of fixed batch runs the scans in chunks."""

    KIND = INDOORBEV_KIND

    def __init__(self, onnx_path: str, threads: Optional[int] = None, providers: Optional[Sequence[str]] = None,
                 manifest: Optional[ExportManifest] = None, overflow: str = 'crop'):
        super().__init__(onnx_path, threads, providers, manifest)
        self.spec = self.manifest.extra[INDOORBEV_KIND]
        self.overflow = overflow
        batch = self.manifest.inputs['points']['shape'][0]
        self.chunk = None if batch == 'B' else int(batch)

    def run(self, arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        """Raw graph outputs (numpy) of checked inputs (points, num_points)."""
        return self.run_graph(arrays)

    def predict_tensors(self, scans: Sequence[torch.Tensor]) -> Dict[str, torch.Tensor]:
        """B scans -> the graph's outputs (B, ...) as tensors (chunks of the exported batch, the last padded)."""
        points, counts = pad_scans(scans, self.spec, self.overflow, self.path)
        step = self.chunk or max(len(scans), 1)
        parts = []
        for start in range(0, len(scans), step):
            p, c = points[start:start + step], counts[start:start + step]
            short = step - len(p)
            if short:  # the last chunk of a fixed-batch graph: empty scans after it, dropped below
                p = torch.cat([p, p.new_zeros(short, *p.shape[1:])])
                c = torch.cat([c, c.new_zeros(short)])
            out = self.run(dict(points=p.numpy(), num_points=c.numpy()))
            parts.append({k: torch.from_numpy(v[:step - short]) for k, v in out.items()})
        return {k: torch.cat([part[k] for part in parts]) for k in POINT_OUTPUTS}

    def predict(self, batch: dict) -> List[dict]:
        if not len(batch['points']):
            return []
        return split_mask_outputs(self.predict_tensors(batch['points']), batch.get('metas'), self.spec)
